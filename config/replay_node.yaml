# replay_node (matatee_sim): a recorded bag back onto the graph at its original timing.
# Other nodes run with use_sim_time:=true when publish_clock is true.
replay_node:
  ros__parameters:
    bag: ""                   # bag folder to replay; required (default "")
    rate: 1.0                 # playback speed, bag s per wall s (default 1.0)
    loop: false               # start again at the end (default false)
    publish_clock: true       # publish /clock with the bag's receive times (default true)
    clock_rate: 100.0         # Hz, /clock messages per wall second (default 100.0)
    topics: ["*"]             # topics to replay, names or fnmatch patterns (default ["*"])
    exclude: ["/clock", "/rosout", "/parameter_events"]  # never replayed (default as shown)
    start_offset: 0.0         # s into the bag where playback starts (default 0.0)
    delay: 0.0                # s between the latched messages and the first timed one (default 0.0)
    wait_for_subscribers: false  # hold playback until every replayed topic has a subscriber (default false)
    wait_for_node: ""         # node (e.g. recorder_node) that must subscribe to every replayed topic first; "" = none (default "")
    wait_for_consumers: [""]  # nodes (e.g. [localization_node]) subscribed and matched on the replayed topics they
                              # take before playback, so they get the first messages; [""] = none (default [""])
    wait_timeout: 10.0        # s, longest wait for subscribers (default 10.0)
    queue_depth: 100          # messages, KEEP_LAST depth of the volatile publishers (default 100)
    exit_on_end: true         # shut down when playback ends, unless looping (default true)
