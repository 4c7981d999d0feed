"""The physical rig over ROS 2: its adapter (rig.py), settings (config.py), the wait for each frame
(frame_wait.py), and the simulator behind the same interface (fake_cyberrunner.py)."""
