"""Shared fixtures. DDS stays on this host for every test process; each DDS test leases a domain of its own."""
import os
import signal
from pathlib import Path

# A suite started in the background of a non-interactive shell (`cmd &`, nohup, some CI runners)
# inherits SIGINT ignored, and so would every process it starts: the Ctrl-C tests (a campaign's
# --resume, the launcher's exit 130, ros2run) would test nothing. Python's own handler here makes
# every child start with SIGINT at its default again (exec resets handled signals).
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("RVD_PROGRESS", "0")
# the test's own participants announce themselves like the nodes do (30 x 0.1 s at start: a node started
# later still hears them at once; Fast DDS's default would wait for its next announcement, 3 s)
os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(Path(__file__).resolve().parents[1] / "ros2_ws" / "src"
                                                            / "rvd_ros" / "config" / "fastdds_discovery.xml"))

import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

# numba compiles on first call: no per-example deadline.
settings.register_profile("rvd", deadline=None, max_examples=100)
settings.load_profile("rvd")


def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (``scripts/test.sh``: ``-n 2 --dist loadgroup``) the DDS tests are one unit of
    work, run first and one after another on one worker, as in a serial run; the other tests (no DDS
    participant of their own: library, CLIs, files) share the other workers. docs/verification.md,
    "The suite under load"."""
    if getattr(config.option, "dist", "no") == "no":
        return
    dds = [item for item in items if item.get_closest_marker("ros")]
    for item in dds:
        item.add_marker(pytest.mark.xdist_group("dds"))
    items[:] = dds + [item for item in items if not item.get_closest_marker("ros")]


@pytest.fixture(scope="session", autouse=True)
def _session_domain():
    """A leased ROS_DOMAIN_ID for anything in this test process that does not lease its own."""
    from rvd.system import domain
    if "ROS_DOMAIN_ID" in os.environ:
        yield int(os.environ["ROS_DOMAIN_ID"])
        return
    lease = domain.lease()
    os.environ["ROS_DOMAIN_ID"] = str(lease.domain_id)
    yield lease.domain_id
    lease.release()


@pytest.fixture(scope="session")
def workspace(tmp_path_factory):
    """rvd_ros and rvd_example_pd built once with colcon into a temporary build/install (works from a clean clone)."""
    from rvd.system.launcher import Workspace
    ws = Workspace.under(tmp_path_factory.mktemp("ros_ws"))
    ws.build()
    return ws
