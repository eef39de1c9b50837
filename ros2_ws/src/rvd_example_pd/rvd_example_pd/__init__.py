"""Example PD controller for the rvd rendezvous interface (no dependency on the rvd library)."""
