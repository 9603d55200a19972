"""The ROS 2 side: the topic contract's message types and QoS, the nodes, the launcher."""
