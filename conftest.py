"""Make the ament_python packages importable from the source tree, so kernel tests run
without a colcon build; node tests use the built install/ space through tests/support."""
import pathlib
import sys

_root = pathlib.Path(__file__).parent
for _pkg in sorted((_root / "src").iterdir()):
    if (_pkg / "setup.py").exists() and str(_pkg) not in sys.path:
        sys.path.insert(0, str(_pkg))


import pytest  # noqa: E402


@pytest.fixture
def ros_session():
    """A private ROS domain for one test; every process it starts is stopped afterwards."""
    from nanopos_tools.testing import RosTestSession

    session = RosTestSession()
    try:
        yield session
    finally:
        session.close()
