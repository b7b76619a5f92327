# Parameters of the `viewer` node (mobi_viewer): every field of ViewerSettings (docs/viewer.md).
viewer:
  ros__parameters:
    host: "127.0.0.1"          # address both servers bind to (loopback only)
    port: 8765                 # Foxglove WebSocket port (0: any free port)
    http_port: 8766            # status page HTTP port (0: any free port)
    port_fallback: true        # a port in use -> take a free one (the log names it)
    rate: 10.0                 # [Hz] wall: sampling of the high-rate topics, page updates
    map_frame: "map"
    odom_frame: "odom"
    base_frame: "base_link"
    robot_description: ""      # robot.yaml path ('' = the shipped one)
    forward_tf: true           # forward /tf and /tf_static (when tf2_msgs imports)
    title: "Mobi"              # the server's name in Foxglove and the page's title
