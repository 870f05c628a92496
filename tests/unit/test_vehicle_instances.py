"""vehicle.instances: the options of N hosted vehicles are those of N `quadsto-vehicle
--instance i` (PX4 addressing, the fleet's spawn homes), and conflicts are refused."""

from __future__ import annotations

import pytest

from quadsto_sitl.errors import ConfigError
from quadsto_sitl.fleet_plan import plan
from quadsto_sitl.formation import home_arg
from vehicle.cli import build_parser, config_from_args
from vehicle.instances import check_addresses, split_instances
from vehicle.telemetry import Home


def _split(*argv: str):
    return split_instances(build_parser().parse_args(list(argv)), Home())


def _cfgs(*argv: str):
    return [config_from_args(ns) for ns in _split(*argv)]


def test_without_instances_the_options_are_untouched():
    ns = build_parser().parse_args(["--instance", "3", "--offboard-target", "127.0.0.1:9"])
    assert split_instances(ns, Home()) == [ns]


def test_instances_get_px4_addressing_as_separate_processes_would():
    hosted = _cfgs("--instance", "2", "--instances", "3")
    alone = [config_from_args(build_parser().parse_args(["--instance", str(i)]))
             for i in (2, 3, 4)]
    assert [c.sysid for c in hosted] == [3, 4, 5]
    assert [c.resolved() for c in hosted] == [c.resolved() for c in alone]
    assert [(c.zenoh_listen_endpoint(), c.zenoh_name) for c in hosted] == [
        (f"tcp/127.0.0.1:{7447 + i}", f"quad{1 + i}") for i in (2, 3, 4)]
    check_addresses(hosted)


@pytest.mark.parametrize("formation", ["line", "grid", "circle"])
def test_spawn_homes_are_the_fleets(formation):
    """The host spawns instance j where `quadsto-sitl fleet` spawns member j (same --home text,
    so the same floats)."""
    members = plan(5, formation, 4.0)
    nss = _split("--instances", "5", "--formation", formation, "--spacing-m", "4",
                 "--home", home_arg(members[0].home))
    assert [ns.home for ns in nss] == [home_arg(m.home) for m in members]


def test_one_home_per_instance():
    homes = "47.1,8.5,400;47.2,8.6,401;47.3,8.7,402"
    assert [ns.home for ns in _split("--instances", "3", "--home", homes)] == homes.split(";")
    with pytest.raises(ConfigError, match="--home: 3 homes for 2 instances"):
        _split("--instances", "2", "--home", homes)
    with pytest.raises(ConfigError, match="conflicting options: --home with one home per"):
        _split("--instances", "3", "--home", homes, "--formation", "grid")


def test_the_origin_vehicle_keeps_its_home_as_given():
    assert _split("--instances", "2", "--home", "47.1234567891234,8.5,400")[0].home == \
        "47.1234567891234,8.5,400"


def test_per_instance_values_and_shared_ones():
    nss = _split("--instances", "2", "--offboard-target", "127.0.0.1:7001, 127.0.0.1:7002",
                 "--gcs-bind", "127.0.0.1:0", "--gcs-target", "127.0.0.1:9999",
                 "--tlog", "a.tlog,b.tlog", "--vehicle-name", "red,blue")
    assert [ns.offboard_target for ns in nss] == ["127.0.0.1:7001", "127.0.0.1:7002"]
    assert [ns.gcs_bind for ns in nss] == ["127.0.0.1:0"] * 2  # a free port each
    assert [ns.gcs_target for ns in nss] == ["127.0.0.1:9999"] * 2  # the one ground station
    assert [(ns.tlog, ns.vehicle_name) for ns in nss] == [("a.tlog", "red"), ("b.tlog", "blue")]
    check_addresses([config_from_args(ns) for ns in nss])


@pytest.mark.parametrize("argv, message", [
    (("--instances", "2", "--offboard-bind", "127.0.0.1:0,127.0.0.1:14540"),
     "instance 0's controller port 14540 is instance 1's offboard bind"),
    (("--instances", "2", "--gcs-bind", "127.0.0.1:7000,127.0.0.1:7000"),
     "instance 1's GCS bind and instance 0's GCS bind are both UDP port 7000"),
    (("--instances", "2", "--zenoh-endpoint", "tcp/127.0.0.1:7500,tcp/127.0.0.1:7500"),
     "would share the Zenoh endpoint tcp/127.0.0.1:7500"),
])
def test_address_conflicts(argv, message):
    with pytest.raises(ConfigError, match=message):
        check_addresses(_cfgs(*argv))


def test_no_zenoh_needs_no_distinct_endpoints():
    check_addresses(_cfgs("--instances", "2", "--no-zenoh", "--zenoh-endpoint",
                          "tcp/127.0.0.1:7500,tcp/127.0.0.1:7500"))
