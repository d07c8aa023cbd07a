"""Reliability tools of the graph (issue 39): the simulator soak (:mod:`.soak`, ROS-free), the malformed-message
fuzzer (:mod:`.malformed` and :mod:`.bases` build the messages, ROS message types only; :mod:`.fuzz` drives a
node over DDS) and the long forms' figures (:mod:`.report`). ``gwnav reliability``
(:mod:`guidewire_bringup.reliability_cli`) runs them."""
