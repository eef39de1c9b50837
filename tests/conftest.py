"""Shared fixtures. DDS stays on this host for every test process (see README)."""
import os

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))

from hypothesis import settings  # noqa: E402

# numba compiles on first call: no per-example deadline.
settings.register_profile("rvd", deadline=None, max_examples=100)
settings.load_profile("rvd")
