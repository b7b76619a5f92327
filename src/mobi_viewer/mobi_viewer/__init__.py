"""The live view of Mobi: Foxglove WebSocket server and the status page (docs/viewer.md)."""
