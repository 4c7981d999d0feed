"""The real rig's ROS 2 interface: its messages and their CDR (messages.py), where they live in Zenoh for the
bridge and for rmw_zenoh (keys.py), the graph's liveliness tokens (graph.py) and MCAP recordings (mcap.py)."""
