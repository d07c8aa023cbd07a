"""What every node of the workspace shares, simulated device or perception or controller: the topics' QoS, the
message conversions and layouts, the node start-up helpers and the device safety layer. It depends on no other
workspace package, so each package can take it without reaching into another (and a real device driver can too)."""
