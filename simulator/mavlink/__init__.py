"""MAVLink edge of the simulator: pure translation between the wire and the domain model."""
