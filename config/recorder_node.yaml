# recorder_node (matatee_drivers): every topic of a run into one rosbag2 bag, MCAP storage,
# metadata.yaml version 9, under <bag_root>/<YYYYmmdd-HHMMSS>_<scenario>/.
# After a SIGKILL the bag has no metadata.yaml and no MCAP summary: `matatee bag repair BAG`.
recorder_node:
  ros__parameters:
    bag_root: ""              # directory for the bag folder; "" = <repo>/bags (default "")
    scenario: "run"           # scenario name, the bag folder's suffix (default "run")
    bag_path: ""              # full bag folder path, must not exist; overrides bag_root/scenario (default "")
    topics: ["*"]             # topics to record, names or fnmatch patterns; ["*"] = all (default ["*"])
    exclude: ["/rosout", "/parameter_events"]  # topics never recorded (default as shown)
    discovery_period: 0.5     # s, how often new topics are looked for (default 0.5)
    queue_depth: 1000         # messages, KEEP_LAST depth of every subscription (default 1000)
    chunk_size: 262144        # bytes per MCAP chunk; a SIGKILL loses at most the open chunk (default 262144)
    flush_period: 1.0         # s, a chunk older than this is written even if not full; 0 = size only (default 1.0)
    compression: "none"       # MCAP chunk compression: "none" | "zstd" (default "none")
    max_duration: 0.0         # s, stop after this long; 0 = until SIGINT/SIGTERM (default 0.0)
    diagnostics_period: 1.0   # s between /diagnostics reports (default 1.0)
