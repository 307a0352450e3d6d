"""The lab PKI (real X.509 files) and the access-control rules built from it, without a network."""

from __future__ import annotations

import json
import stat

import pytest
import zenoh

from eventstl.cli import main
from eventstl.spec.errors import MissionError
from eventstl.wire.acl import Flow, Message, access_control, allows, rights
from eventstl.wire.identity import Role
from eventstl.wire.keys import FleetKeys
from eventstl.wire.pki import identities, init_lab, issue, load_identity
from eventstl.wire.session import Security, session_config

KEYS = FleetKeys("lab")
ROBOTS = ("r1", "r2")
EVENTS = ("alarm",)


@pytest.fixture
def lab(tmp_path):
    directory = tmp_path / "pki"
    init_lab(directory, ROBOTS, operators=["alice"], observers=["watcher"], mocap=["vicon"])
    return directory


def _grants(lab, name):
    identity = next(found for found in identities(lab) if found.name == name)
    return rights(identity, KEYS, ROBOTS, EVENTS)


def _may(grants, message, flow, key):
    return allows(grants, message, flow, key)


def test_init_writes_one_key_and_certificate_per_identity_with_private_keys(lab):
    names = {identity.name: identity.role for identity in identities(lab)}
    assert names == {"base": Role.BASE, "r1": Role.ROBOT, "r2": Role.ROBOT,
                     "alice": Role.OPERATOR, "watcher": Role.OBSERVER, "vicon": Role.MOCAP}
    for path in lab.glob("*.key"):
        assert stat.S_IMODE(path.stat().st_mode) == 0o600, path
    assert load_identity(lab, "r1").role is Role.ROBOT


def test_a_certificate_of_another_ca_is_neither_loaded_nor_granted(lab, tmp_path):
    other = tmp_path / "other"
    init_lab(other, ["r9"])
    (lab / "r9.pem").write_bytes((other / "r9.pem").read_bytes())
    (lab / "r9.key").write_bytes((other / "r9.key").read_bytes())
    assert "r9" not in {identity.name for identity in identities(lab)}
    with pytest.raises(MissionError, match="not signed by the directory's ca.pem"):
        load_identity(lab, "r9")


def test_a_key_that_is_not_the_certificates_is_refused(lab):
    (lab / "r1.key").write_bytes((lab / "r2.key").read_bytes())
    with pytest.raises(MissionError, match="does not belong to r1.pem"):
        load_identity(lab, "r1")


def test_issue_adds_an_identity_and_refuses_a_second_ca(lab):
    issue(lab, "bob", Role.OPERATOR)
    assert load_identity(lab, "bob").role is Role.OPERATOR
    with pytest.raises(MissionError, match="already holds a CA"):
        init_lab(lab, ["r1"])
    with pytest.raises(MissionError, match="only it has role base"):
        issue(lab, "mallory", Role.BASE)


def test_a_robot_may_publish_only_its_own_state_feedback_and_token(lab):
    r2 = _grants(lab, "r2")
    assert _may(r2, Message.PUT, Flow.INGRESS, KEYS.robot_state("r2"))
    assert _may(r2, Message.PUT, Flow.INGRESS, KEYS.robot_feedback("r2"))
    assert _may(r2, Message.PUT, Flow.EGRESS, KEYS.estop_state)  # it hears the base's estop
    assert _may(r2, Message.LIVELINESS_TOKEN, Flow.INGRESS, KEYS.alive("robot", "r2"))
    assert _may(r2, Message.PUT, Flow.EGRESS, KEYS.plan)  # it hears the plan
    assert _may(r2, Message.PUT, Flow.EGRESS, KEYS.feedback)  # and the base's `run_ended`
    assert _may(r2, Message.QUERY, Flow.INGRESS, KEYS.mission)
    for key in (KEYS.robot_state("r1"), KEYS.plan, KEYS.events, KEYS.estop, KEYS.event("alarm"),
                KEYS.mocap("r2"), KEYS.robot_feedback("r1"), KEYS.feedback, KEYS.estop_state):
        assert not _may(r2, Message.PUT, Flow.INGRESS, key), key
    assert not _may(r2, Message.DECLARE_QUERYABLE, Flow.INGRESS, KEYS.mission)
    assert not _may(r2, Message.LIVELINESS_TOKEN, Flow.INGRESS, KEYS.alive("base", "x"))
    assert not _may(r2, Message.LIVELINESS_TOKEN, Flow.INGRESS, KEYS.alive("robot", "r1"))
    # the agents' tokens carry their Zenoh session: r2's own, never r1's
    assert _may(r2, Message.LIVELINESS_TOKEN, Flow.INGRESS, KEYS.alive("robot", "r2", "a1b2"))
    assert not _may(r2, Message.LIVELINESS_TOKEN, Flow.INGRESS, KEYS.alive("robot", "r1", "a1b2"))
    assert _may(r2, Message.PUT, Flow.EGRESS, KEYS.robot_pose("r2"))  # it hears its pose
    assert not _may(r2, Message.PUT, Flow.INGRESS, KEYS.robot_pose("r2"))  # never sets it


def test_operators_command_observers_only_watch_mocap_only_publishes_poses(lab):
    alice, watcher, vicon = (_grants(lab, name) for name in ("alice", "watcher", "vicon"))
    for key in (KEYS.event("alarm"), KEYS.estop):
        assert _may(alice, Message.PUT, Flow.INGRESS, key)
        assert not _may(watcher, Message.PUT, Flow.INGRESS, key)
        assert not _may(vicon, Message.PUT, Flow.INGRESS, key)
    assert _may(alice, Message.PUT, Flow.INGRESS, KEYS.robot_pose("r1"))  # eventstl pose
    assert not _may(watcher, Message.PUT, Flow.INGRESS, KEYS.robot_pose("r1"))
    assert not _may(alice, Message.PUT, Flow.INGRESS, KEYS.event("other"))  # not the mission's
    assert not _may(alice, Message.PUT, Flow.INGRESS, KEYS.plan)
    for grants in (alice, watcher):
        assert _may(grants, Message.DECLARE_SUBSCRIBER, Flow.INGRESS, KEYS.any_robot_state)
        assert _may(grants, Message.PUT, Flow.EGRESS, KEYS.robot_state("r1"))
    assert _may(vicon, Message.PUT, Flow.INGRESS, KEYS.mocap("r1"))
    assert not _may(vicon, Message.PUT, Flow.INGRESS, KEYS.robot_state("r1"))
    assert not any(grant.flow is Flow.INGRESS and grant.message is Message.PUT for grant in watcher)


def test_nobody_is_granted_the_base_stations_keys_and_unknown_robots_get_nothing(lab):
    issue(lab, "r7", Role.ROBOT)  # a robot the mission does not have
    assert _grants(lab, "r7") == []
    assert _grants(lab, "base") == []
    for identity in identities(lab):
        grants = rights(identity, KEYS, ROBOTS, EVENTS)
        for key in (KEYS.plan, KEYS.events, KEYS.feedback, KEYS.estop_state):
            assert not _may(grants, Message.PUT, Flow.INGRESS, key), identity.name
        assert not _may(grants, Message.DECLARE_QUERYABLE, Flow.INGRESS, KEYS.mission)
        assert not _may(grants, Message.REPLY, Flow.INGRESS, KEYS.mission)
        assert not _may(grants, Message.LIVELINESS_TOKEN, Flow.INGRESS, KEYS.alive("base", "b"))


def test_the_access_control_is_a_valid_default_deny_zenoh_config(lab):
    rules = access_control(identities(lab), KEYS, ROBOTS, EVENTS)
    assert rules["default_permission"] == "deny"
    assert {subject["id"] for subject in rules["subjects"]} == {"r1", "r2", "alice", "watcher",
                                                                "vicon"}
    security = Security.from_directory(lab, "base")
    config = session_config("router", listen="tls/127.0.0.1:0",
                            security=Security(security.ca, security.identity, rules))
    assert json.loads(config.get_json("access_control"))["enabled"] is True
    assert isinstance(config, zenoh.Config)


def test_a_secure_session_refuses_plain_endpoints(lab):
    with pytest.raises(MissionError, match="tls/HOST:PORT endpoints only"):
        session_config("client", connect="tcp/127.0.0.1:7447",
                       security=Security.from_directory(lab, "r1"))


def test_pki_command_writes_a_lab_and_bad_input_exits_2(tmp_path, capsys):
    directory = tmp_path / "lab"
    assert main(["pki", "init", str(directory), "--robots", "r1,r2", "--base-host",
                 "base.lab", "--base-host", "10.0.0.1"]) == 0
    assert {identity.name for identity in identities(directory)} == {"base", "r1", "r2",
                                                                     "operator"}
    assert main(["pki", "issue", str(directory), "viewer", "--role", "observer"]) == 0
    assert load_identity(directory, "viewer").role is Role.OBSERVER
    assert main(["pki", "init", str(directory), "--robots", "r1"]) == 2
    assert main(["pki", "init", str(tmp_path / "x"), "--robots", "r1,r1"]) == 2
    assert main(["pki", "issue", str(tmp_path / "none"), "r3", "--role", "robot"]) == 2
    (tmp_path / "a-file").write_text("")
    assert main(["pki", "init", str(tmp_path / "a-file" / "lab"), "--robots", "r1"]) == 2
    assert "error:" in capsys.readouterr().err


def test_fleet_commands_refuse_contradictory_or_missing_security_options(lab, tmp_path, capsys):
    for argv, complaint in (
        (["estop", "--identity", "alice"], "give --secure DIR as well"),
        (["estop", "--secure", str(tmp_path / "nowhere")], "not a lab PKI directory"),
        (["estop", "--secure", str(lab), "--identity", "mallory"], "no certificate for identity"),
        (["estop", "--secure", str(lab), "--identity", "alice", "--connect", "tcp/127.0.0.1:9"],
         "tls/HOST:PORT"),
        (["calibrate", "r1", "--identity", "r1"], "give --secure DIR as well"),
        (["calibrate", "r1", "--secure", str(lab), "--identity", "mallory"],
         "no certificate for identity"),
        (["console", "--identity", "alice"], "give --secure DIR as well"),
        (["pose", "r1", "0", "0", "0", "--identity", "alice"], "give --secure DIR as well"),
    ):
        assert main(argv) == 2, argv
        assert complaint in capsys.readouterr().err, argv
