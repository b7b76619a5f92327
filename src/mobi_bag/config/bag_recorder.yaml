# Defaults of the bag recorder (mobi_bag.recorder_node, settings mobi_bag.recorder.RecorderSettings).
# `bag record` sets these from its options; docs/bags.md describes each.
bag_recorder:
  ros__parameters:
    output: ""                 # bag directory; empty = rosbag2_YYYY_MM_DD-HH_MM_SS
    topics: [""]               # exact topic names; [""] = none listed (then all topics)
    all_topics: false
    regex: ""
    exclude: ""
    include_hidden: false
    compression: none          # none | zstd (MCAP chunk compression)
    max_bag_size: 0            # [bytes] split; 0 = never
    max_bag_duration: 0.0      # [s] split; 0 = never
    chunk_size: 1048576        # [bytes] uncompressed chunk size
    chunk_interval: 0.5        # [s] a chunk reaches the disk at least this often
    stamp: receive             # receive | sim (with use_sim_time: true)
    discovery_period: 0.2      # [s] graph polling for new topics
    queue_depth: 0             # 0 = keep all; else keep last N
    poll_period: 0.01          # [s] take queued messages this often
    drain_batch: 1000          # messages of one topic per poll at most
    drain_time: 0.3            # [s] on stop, take until quiet this long
    drain_limit: 1.5           # [s] on stop, take at most this long (live publishers never fall quiet)
    status_period: 1.0         # [s] /diagnostics
