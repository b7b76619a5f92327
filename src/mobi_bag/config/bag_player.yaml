# Defaults of the bag player (mobi_bag.player_node, settings mobi_bag.player.PlayerSettings).
# `bag play` sets these from its options; docs/bags.md describes each.
bag_player:
  ros__parameters:
    bag: ""                    # bag directory or .mcap file (required)
    rate: 1.0
    loop: false
    start_offset: 0.0          # [s]
    duration: 0.0              # [s]; 0 = to the end
    topics: [""]               # [""] = all
    remap: [""]                # each "from:=to"
    clock: 0.0                 # [Hz] /clock from bag time; 0 = off
    start_paused: false
    queue_depth: 1000
    wait_for_matched: 2.0      # [s]
    delay: 0.0                 # [s]
    keyboard: true
