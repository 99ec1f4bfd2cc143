"""fdq_experiments: the drivers of the paper's experiments, over the library and the nodes.

The product is fdq_core (the method, ROS-free) and fdq_ros (the task contract, the converter, the sim,
the nodes and their tools). What only reproduces or extends the paper's measurements lives here: the
main job (`make main`: vanilla and pretrained side by side over topics), the offline study and its
tables (`fdq-study`), the online study (`fdq-online-study`), the D4RL-style dataset recipe
(`fdq-d4rl-data`) and the dynamics-monitor study (`fdq-monitor-study`). Imports point one way: these
modules use fdq_core and fdq_ros, never the reverse (test/project/test_layout.py).
"""
