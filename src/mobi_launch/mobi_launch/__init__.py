"""The Mobi launcher: profiles of nodes as processes, supervision, clean shutdown; the command line."""
