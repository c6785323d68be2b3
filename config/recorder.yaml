# Parameters of the recorder node (ros2 run dwmr_stsmc recorder --ros-args --params-file ...).
# All are read-only once the node runs. Topics are relative names (resolved in the node's
# namespace and remappable) or absolute ones; ["*"] records every topic of the graph.
recorder:
  ros__parameters:
    output: "bags/run"            # bag directory to create (must not exist)
    topics: ["cmd_vel", "odom", "ground_truth", "reference", "reference_sample",
             "controller_state", "/diagnostics", "/tf", "/clock"]
    flush_period: 0.5             # s, in (0, 1]: a SIGKILL loses at most about this much
    max_duration_s: 0.0           # split into <name>_<i>.mcap after this long (0: never)
    max_size_mb: 0.0              # ... or after this size (0: never)
    discovery_period: 0.5         # s between polls of the graph for the topics
    compression: "none"           # none, zstd or lz4 (per MCAP chunk)
    fsync: true                   # fsync at every flush (survives power loss too)
    queue_depth: 20000            # subscription history depth (deeper than the publishers')
    diagnostics_period: 1.0       # s between /diagnostics reports
    use_sim_time: false           # true when a simulator publishes /clock
