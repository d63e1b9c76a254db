"""Bag player: publishes a rosbag2 (MCAP or sqlite3) onto ROS topics, without rosbag2.

There is no ``ros2 bag play`` on PyPI, so the bag is read with the pure-Python ``rosbags``
(:class:`rosbags.highlevel.AnyReader`, typestore ``ROS2_JAZZY``) and each message's stored CDR
bytes are handed to ``Publisher.publish`` as they are (no deserialisation: every type plays
exactly as recorded, and an int in a float field cannot be corrupted on the way). Publishers
are created with the rclpy class of each connection's type (``std_msgs/msg/Float64`` ->
``std_msgs.msg.Float64``), so the type must be installed.

Pacing (one of):

- a rate factor ``r > 0``: the message recorded at bag time ``t`` goes out at wall time
  ``start + (t - t_start) / r`` (1.0: the original timing, 10: ten times faster);
- ``max``: as fast as possible; every ``ack_every`` messages the player waits until every
  reliable subscriber has acknowledged what was sent (``Publisher.wait_for_all_acked``), so the
  publisher's history (KEEP_LAST ``depth``) never overwrites an unacknowledged message;
- ``follow_clock``: another node (e.g. ``virtual_patient`` in lockstep) is the clock master;
  the message at bag offset ``d`` (ns after the start) goes out once that node's ``/clock``
  reads ``d`` or more. With ``coalesce`` only the newest due message of each topic goes out per
  tick (a lockstep consumer takes one input per step; the others are counted as skipped).

``clock_hz`` publishes ``rosgraph_msgs/Clock`` on ``/clock`` carrying the bag time, like
``ros2 bag play --clock``: at that frequency of wall time, and also just before any message
whose time is past the last clock sent, so a ``use_sim_time`` consumer's clock is never behind
the message it gets. A bag's own ``/clock`` is then not played (two time sources would make the
consumer's time jump back and forth); nor with ``follow_clock``.

Topic names are the bag's: ``ros2 bag record`` stores absolute names (``/heart_rate``), which
play as they are; a relative name (``heart_rate``, e.g. from ``t1d-ap import-csv``) resolves in
the player's namespace (``--ros-args -r __ns:=/p1``). Remaps (``from:=to``) are ROS remap rules
given to the node, matched on the resolved name.

A bag whose recorder was killed (an MCAP without summary, no metadata.yaml) is played from a
repaired copy (:func:`t1d_ap.bag.open_bag`, a note says what was kept); what is not a bag, a
damaged bag or a broken metadata.yaml is a ValueError naming the problem. Topics the bag lists
without a single message (a recorder's silent topics) are not played: no publisher would ever
send on them, and ``wait_for_subscribers`` would wait on them in vain.

``--loop`` repeats the bag with a period of its span plus its median message spacing (so the
first message of a repetition comes one sample after the last one, not on top of it); the
bag's time, and so ``/clock``, starts again with each repetition, as with ``ros2 bag play``.

Modules: :mod:`~t1d_ap.replay.options` (:class:`ReplayOptions`, ROS-free),
:mod:`~t1d_ap.replay.plan` (:class:`BagPlan`: what to play, read with rosbags, no rclpy) and
:mod:`~t1d_ap.replay.node` (the :class:`Replay` node and its three pacers); message types by
name come from :mod:`t1d_ap.message_types`, the writers' Fast DDS profile (a 5-ms heartbeat)
from :func:`t1d_ros.environment.use_fast_heartbeat`. This package imports none of them, so
``t1d-ap`` can read the defaults of the options without loading rclpy.
"""
