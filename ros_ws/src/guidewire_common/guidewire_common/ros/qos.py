"""QoS profiles of the simulator's topics (one place, so subscribers and the bag tools can match them).

==============================  ====================================  =================================================
stream                          profile                               why
==============================  ====================================  =================================================
``/clock``                      reliable, volatile, keep last 1       matches rclpy/rclcpp's best-effort clock
                                                                      subscribers and reliable ones (Gazebo does the
                                                                      same); only the newest time matters
``/joint_states``               reliable, volatile, keep last 10      ros2_control joint_state_broadcaster convention
``guidewire_controller/         reliable, volatile, keep last 10      ros2_control forward command controller convention
commands`` (subscription)                                             (a best-effort publisher does not match it)
``guidewire/shape_truth``       best effort, volatile, keep last 5    sensor data: a lost pose array is replaced by the
                                                                      next one (``qos_profile_sensor_data``);
                                                                      subscribe best effort
``vessels/centerlines_truth``   reliable, transient local, keep 1     latched: republished only when the vessels move
``navigation/target``           reliable, transient local, keep 1     latched: one per episode
``navigation/episode``          reliable, transient local, keep 10    latched events: late joiners see the recent ones
``fbg/strain``,                 reliable, volatile, keep last 10      every interrogator sample feeds the shape: none
``guidewire/introducer_pose``                                         may be lost (and replays stay deterministic)
``guidewire/tip_shape``         best effort, volatile, keep last 5    as ``shape_truth`` (the sensed shape in its place)
``fluoro/image``,               reliable, volatile, keep last 5       every frame reaches the motion network (256 x 256
``fluoro/camera_info``,                                               float32 = 256 KiB at 15 Hz: no loss on loopback,
``fluoro/extrinsics``                                                 FACTS); camera_info/extrinsics per frame
``vessels/centerlines``         reliable, transient local, keep 1     latched like the truth: the newest prediction
``*/diagnostics`` (latency)     reliable, volatile, keep last 10      per-frame figures for the run script
==============================  ====================================  =================================================
"""
from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

CLOCK = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.VOLATILE)
JOINT_STATES = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
COMMANDS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
SHAPE = qos_profile_sensor_data   # best effort, volatile, keep last 5
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
CENTERLINES = LATCHED
TARGET = LATCHED
FBG_STRAIN = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
INTRODUCER = FBG_STRAIN
TIP_SHAPE = SHAPE
FLUORO = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)
DIAGNOSTICS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
EPISODE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
