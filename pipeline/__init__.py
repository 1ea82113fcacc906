"""pipeline: the application (sessions, jaw kinematics, tables, muscles, Rerun logging, command line)."""
