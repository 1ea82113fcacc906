"""replay: the 6-UPS Stewart robot (geometry, kinematics, dynamics, control, contact, closed-loop simulation)."""
