"""Everything that talks DDS: the nodes and what they stand on.

- ``nodes``: the controller, simulator, reference and recorder nodes (``ros2 run dwmr_stsmc
  NAME``), each beside its pure counterpart (``control_loop``, ``sim_loop``,
  ``follow_logic``), which runs and is tested without ROS;
- ``wire``: messages <-> core types, the tick's messages as CDR bytes, the topics' QoS;
- ``process``: how a node runs as a process (executor, signals, the zygote, ``procs`` for
  the tools and tests that start nodes, the loopback DDS environment);
- ``params``, ``param_files``: the nodes' parameters and params files; ``player``: the DDS
  side of ``dwmr play``; ``probe``: an rclpy node inside a tool or test process.
"""
