"""`nanopos node list` never prints an empty or partial list while nodes run (issue 21 item 4: any
faster discovery rule must keep this; a 0.5-1 s settle rule was tried and gave partial lists: one
participant's nodes can arrive ~2 s after another's)."""
from __future__ import annotations

import json

import pytest

pytestmark = pytest.mark.ros

NODES = {"/stage", "/trajectory"}


@pytest.mark.parametrize("path", [(), ("--no-daemon",)], ids=["daemon", "direct"])
def test_node_list_never_prints_an_empty_or_partial_list_while_nodes_run(ros_session, path) -> None:
    ros_session.start_node("nanopos_plant", "stage")
    ros_session.start_node("nanopos_plant", "trajectory")

    def listed() -> bool:
        result = ros_session.nanopos("node", "list", "--json", *path)
        return result.returncode == 0 and NODES <= set(json.loads(result.stdout))

    assert ros_session.wait_until(listed, 60, 0.5), "the two nodes never showed up"
    # direct: each command is a new participant that discovers the graph from nothing; daemon: one that
    # keeps it (test_cli_daemon covers its first answers and nodes that come and go). Every answer whole.
    for _ in range(5):
        result = ros_session.nanopos("node", "list", "--json", *path, check=True)
        assert NODES <= set(json.loads(result.stdout)), result.stdout
    topics = json.loads(ros_session.nanopos("topic", "list", "--json", *path, check=True).stdout)
    names = {entry["name"] for entry in topics}
    assert {"/x/reference", "/clock"} <= names or "/x/reference" in names, names


def test_node_list_with_nothing_running_is_empty_after_the_discovery_time(ros_session) -> None:
    for path in ((), ("--no-daemon",)):  # the daemon's own node is hidden
        result = ros_session.nanopos("node", "list", "--json", "--discovery", "0.5", *path, check=True)
        assert json.loads(result.stdout) == [], path
