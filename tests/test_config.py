"""Site config: shipped sites load; every error names file + field; zenoh JSON is usable."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from teleop_net.config import (ROLES, SiteConfig, default_site, load_site, parse_site,
                               with_overrides)
from teleop_net.net.zenoh_config import zenoh_config_dict, zenoh_config_json
from teleop_net.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
SITES = sorted((ROOT / "sites").glob("*.toml"))


def test_sites_exist():
    names = {p.name for p in SITES}
    assert {"local.toml", "two_host_master.toml", "two_host_slave.toml",
            "two_host_router.toml"} <= names


@pytest.mark.parametrize("path", SITES, ids=lambda p: p.name)
def test_shipped_sites_load(path):
    site = load_site(path)
    assert isinstance(site, SiteConfig) and site.source == str(path)
    for role in ROLES:
        d = json.loads(zenoh_config_json(site, role))
        assert d["mode"] in ("peer", "client", "router")
        assert d["scouting"]["multicast"]["enabled"] is False


def test_default_site_is_local_toml():
    pkg = ROOT / "teleop_net" / "data" / "local.toml"
    assert pkg.read_text() == (ROOT / "sites" / "local.toml").read_text()
    d = default_site()
    assert d == load_site(ROOT / "sites" / "local.toml")
    assert d.name == "local" and d.run_id == "default" and d.key_prefix == "teleop"
    assert d.realtime.sched_fifo is True and d.realtime.spin_us == 0
    assert d.realtime.priority == 80 and d.record_dir == "runs"


def test_local_topology():
    site = default_site()
    link = json.loads(zenoh_config_json(site, "link"))
    master = json.loads(zenoh_config_json(site, "master"))
    assert link["listen"]["endpoints"] == ["tcp/127.0.0.1:7447"]
    assert link["connect"]["endpoints"] == []
    assert master["connect"]["endpoints"] == ["tcp/127.0.0.1:7447"]
    assert master["listen"]["endpoints"] == ["tcp/127.0.0.1:0"]
    # raw extras deep-merged, endpoints kept
    assert master["connect"]["retry"]["period_init_ms"] == 100


def test_router_site():
    site = load_site(ROOT / "sites" / "two_host_router.toml")
    assert site.role("router") == ("router", ("tcp/10.200.0.1:7447",), ())
    assert site.role("slave") == ("client", (), ("tcp/10.200.0.1:7447",))


def test_two_host_pair():
    m = load_site(ROOT / "sites" / "two_host_master.toml")
    s = load_site(ROOT / "sites" / "two_host_slave.toml")
    assert m.role("link")[1] == ("tcp/10.200.0.1:7447",)
    assert s.role("slave")[2] == ("tcp/10.200.0.1:7447",)
    assert (m.key_prefix, m.run_id) == (s.key_prefix, s.run_id)


def test_minimal_defaults():
    site = parse_site('name = "x"')
    assert site.zenoh.mode == "peer" and site.zenoh.listen == () and site.link.netem is None
    assert site.experiment.duration_s == 20.0 and site.link.order == "fifo"


def test_experiment_profile_takes_a_generator_spec():
    """A site's (and so ``teleop-net link --profile``'s) profile is any profile spec, as the
    README says: a generator spec, not only a shipped name or a CSV."""
    site = parse_site('name = "x"\n[experiment]\nprofile = "constant,T1=0.05,T2=0.07"')
    assert site.experiment.profile == "constant,T1=0.05,T2=0.07"


def err(text, tmp_path, name="site.toml"):
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(InputError) as ei:
        load_site(p)
    return ei.value, str(p)


@pytest.mark.parametrize("text, field, why", [
    ('name = "x"\nbogus = 1', "bogus", "unknown field"),
    ('name = "x"\n[zenoh]\nmode = "peer"\nlisten2 = []', "zenoh.listen2", "unknown field"),
    ('name = "x"\n[nope]\na = 1', "nope", "unknown table"),
    ('name = "x"\n[roles.robot]\nlisten = []', "roles.robot", "unknown table"),
    ('name = "x"\n[zenoh]\nmode = "server"', "zenoh.mode", "not one of"),
    ('name = "x"\n[zenoh]\nlisten = "tcp/1.2.3.4:1"', "zenoh.listen", "list of endpoints"),
    ('name = "x"\n[zenoh]\nlisten = ["tcp/1.2.3.4:1", "tcp/1.2.3.4"]', "zenoh.listen[1]",
     "bad endpoint"),
    ('name = "x"\n[zenoh]\nconnect = ["http/1.2.3.4:80"]', "zenoh.connect[0]", "bad endpoint"),
    ('name = "x"\n[zenoh]\nconnect = ["tcp/1.2.3.4:70000"]', "zenoh.connect[0]", "65535"),
    ('name = "x"\n[roles.link]\nlisten = ["udp/:7447"]', "roles.link.listen[0]", "bad endpoint"),
    ('name = "x"\n[zenoh]\nmulticast_scouting = "no"', "zenoh.multicast_scouting",
     "true or false"),
    ('name = "x"\n[realtime]\nspin_us = 2.5', "realtime.spin_us", "integer"),
    ('name = "x"\n[realtime]\nspin_us = true', "realtime.spin_us", "integer"),
    ('name = "x"\n[realtime]\npriority = 100', "realtime.priority", "outside"),
    ('name = "x"\n[experiment]\nduration_s = -1', "experiment.duration_s", "> 0"),
    ('name = "x"\n[experiment]\nduration_s = "20"', "experiment.duration_s", "number"),
    ('name = "x"\n[experiment]\nseed = -1', "experiment.seed", "outside"),
    ('name = "x"\nrun_id = "a/b"', "run_id", "key expression"),
    ('name = "x"\nkey_prefix = "te*"', "key_prefix", "key expression"),
    ('name = 3', "name", "string"),
    ('run_id = "r"', "name", "missing"),
    ('name = "x"\nzenoh = 3', "zenoh", "table"),
    ('name = "x"\n[zenoh.raw]\nt = 1979-05-27', "zenoh.raw", "JSON"),
    # the experiment and link specs are checked when the site loads, not when a role starts
    ('name = "x"\nrun_id = ".."', "run_id", "not a run name"),
    ('name = "x"\nrun_id = "."', "run_id", "not a run name"),
    ('name = "x"\n[experiment]\ncontroller = "nope"', "experiment.controller", "unknown controller"),
    ('name = "x"\n[experiment]\ncontroller = "proposed,b=inf"', "experiment.controller", "finite"),
    ('name = "x"\n[experiment]\ncontroller = "proposed,n_sub=1e9"', "experiment.controller", "1..1000"),
    ('name = "x"\n[experiment]\nscenario = "moon"', "experiment.scenario", "not one of free, contact"),
    ('name = "x"\n[experiment]\nprofile = "no_such_profile"', "experiment.profile", "not a shipped"),
    ('name = "x"\n[experiment]\nprofile = "constant,T1=-1"', "experiment.profile", "T1"),
    ('name = "x"\n[experiment]\nduration_s = 1e9', "experiment.duration_s", "at most"),
    ('name = "x"\n[experiment]\nduration_s = 1e-9', "experiment.duration_s", "one control period"),
    ('name = "x"\n[experiment]\nseed = 9223372036854775808', "experiment.seed", "outside"),
    ('name = "x"\n[link]\nnetem = "delay 10 parsecs"', "link.netem", "parsecs"),
    ('name = "x"\n[link]\nnetem = "delay 1e308s"', "link.netem", "at most 3600 s"),
    ('name = "x"\n[link]\norder = "random"', "link.order", "not one of fifo, reorder"),
    ('name = "x"\n[link]\npoll_us = 20', "link.poll_us", "neither 0 (on arrival) nor in 50..5000"),
    ('name = "x"\n[link]\npoll_us = -1', "link.poll_us", "outside 0..5000"),
])
def test_errors_name_file_and_field(tmp_path, text, field, why):
    e, path = err(text, tmp_path)
    assert e.where == path
    assert e.what == field
    assert why in e.why
    assert str(e).startswith(path) and "\n" not in str(e)


def test_toml_syntax_error_has_line(tmp_path):
    e, path = err('name = "x"\n\n[zenoh\nmode = "peer"\n', tmp_path)
    assert e.where == f"{path}:3" and e.what == "TOML"


def test_missing_file(tmp_path):
    with pytest.raises(InputError) as ei:
        load_site(tmp_path / "nope.toml")
    assert "nope.toml" in str(ei.value) and "no such file" in str(ei.value)


def test_unknown_role():
    with pytest.raises(InputError):
        zenoh_config_json(default_site(), "robot")


def test_zenoh_config_json_role_overrides():
    site = parse_site('''
name = "x"
[zenoh]
mode = "client"
connect = ["tcp/10.0.0.1:7447"]
[zenoh.raw]
transport = { unicast = { lowlatency = false } }
[zenoh.raw.scouting.gossip]
enabled = false
[roles.router]
mode = "router"
listen = ["tcp/0.0.0.0:7447", "quic/[::1]:7448"]
''')
    r = json.loads(zenoh_config_json(site, "router"))
    assert r["mode"] == "router" and r["listen"]["endpoints"] == ["tcp/0.0.0.0:7447",
                                                                 "quic/[::1]:7448"]
    assert r["connect"]["endpoints"] == ["tcp/10.0.0.1:7447"]
    assert r["scouting"] == {"multicast": {"enabled": False}, "gossip": {"enabled": False}}
    assert r["transport"]["unicast"]["lowlatency"] is False
    c = zenoh_config_dict(site, "slave")
    assert c["mode"] == "client" and c["listen"]["endpoints"] == []


def test_zenoh_accepts_generated_config():
    zenoh = pytest.importorskip("zenoh")
    for p in SITES:
        site = load_site(p)
        for role in ROLES:
            zenoh.Config.from_json5(zenoh_config_json(site, role))


def test_with_overrides():
    site = default_site()
    s2 = with_overrides(site, run_id="r2", experiment={"seed": 5, "duration_s": 3},
                        link={"netem": "delay 10ms"}, record_dir=None)
    assert s2.run_id == "r2" and s2.experiment.seed == 5 and s2.experiment.duration_s == 3.0
    assert s2.experiment.controller == site.experiment.controller
    assert s2.link.netem == "delay 10ms" and s2.record_dir == "runs"
    assert s2.zenoh == site.zenoh and s2.source == site.source
    assert site.run_id == "default"  # original untouched
    with pytest.raises(InputError) as ei:
        with_overrides(site, experiment={"duration_s": 0})
    assert ei.value.where == "command line" and ei.value.what == "experiment.duration_s"
    with pytest.raises(InputError):
        with_overrides(site, bogus=1)


def test_site_order_sets_the_links_delivery_order():
    """[link] order reaches the NM_ORDER of the params the link makes (netem.to_params());
    an order word in the netem string itself wins."""
    from teleop_net.kernels import delayline as dlk
    from teleop_net.cli.runtime import link_netem

    def order_of(text):
        netem = link_netem(parse_site(text))
        nm = dlk.make_netem_params() if netem is None else netem.to_params()
        return int(nm[dlk.NM_ORDER])

    assert order_of('name = "x"\n[link]\norder = "fifo"') == dlk.ORDER_FIFO
    assert link_netem(parse_site('name = "x"\n[link]\norder = "fifo"')) is None
    assert order_of('name = "x"\n[link]\norder = "reorder"') == dlk.ORDER_REORDER
    assert order_of('name = "x"\n[link]\nnetem = "delay 5ms 1ms"\norder = "reorder"') == dlk.ORDER_REORDER
    assert order_of('name = "x"\n[link]\nnetem = "delay 5ms 1ms"\norder = "fifo"') == dlk.ORDER_FIFO
    assert order_of('name = "x"\n[link]\nnetem = "delay 5ms order fifo"\norder = "reorder"') == dlk.ORDER_FIFO
    assert order_of('name = "x"\n[link]\nnetem = "delay 5ms order reorder"') == dlk.ORDER_REORDER
    # the other netem fields are kept
    n = link_netem(parse_site('name = "x"\n[link]\nnetem = "delay 5ms loss 1%"\norder = "reorder"'))
    assert n.delay_s == 0.005 and n.loss_p == 0.01 and n.order == "reorder"


def test_site_choices_match_the_parsers():
    from teleop_net import config, sim
    from teleop_net.model import netem
    assert config.ORDERS == netem.ORDERS
    assert config.SCENARIOS == tuple(sim.SCENARIOS)
