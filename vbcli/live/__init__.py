"""``vbeam live``: the paper's system on a running robot (a ROS 1 node); docs/live.md.

``session`` is the node's logic without ROS (audio blocks, frames and joint
states in; AOI messages, beam blocks and head commands out), ``messages``
the message types it reads and publishes (from their definitions),
``record`` the take a session leaves behind, and ``ros`` the only module that
imports rospy.
"""
