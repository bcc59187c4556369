"""The 3D match as a graph of nodes that exchange ROS 2 messages (thesis §3.4, Figures 3.7-3.16).

:mod:`~hrlctf.nodes.interfaces` holds the message types (read from the ``.msg`` definitions that also make the
ROS 2 package ``ros2/hrlctf_msgs``); :mod:`~hrlctf.nodes.bus` the node and bus interface and the in-process bus;
:mod:`~hrlctf.nodes.dds` the Cyclone DDS bus (``pip install 'hrlctf[nodes]'``). See ``docs/nodes.md``.
"""
