"""Config: the default loads; every error gives the promised line and exit code 2."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from gateway.cli import main
from gateway.common.schema import ConfigError
from gateway.config import DEFAULT_CONFIG, load_config
from gateway.tools.study import MODEL_PRESET_DIR


def test_default_is_valid() -> None:
    cfg = load_config()
    assert cfg.bus.interface == "virtual"
    assert load_config(DEFAULT_CONFIG) == cfg
    assert (cfg.realtime.policy, cfg.realtime.lock_memory, cfg.realtime.cpus) == ("other", False,
                                                                                 ())


def test_the_packaged_controller_is_lash_aware_and_the_presets_differ_where_they_say() -> None:
    """The packaged prediction model carries the drivetrain's lash; `rigid` is the paper's
    section 6.2 model with its own delay and weights; `lash-robust` is the packaged
    controller with its iterations after the inputs. None touches the safety layer or
    brings back the speed term."""
    packaged = load_config()
    rigid = load_config(MODEL_PRESET_DIR / "rigid.yaml")
    robust = load_config(MODEL_PRESET_DIR / "lash-robust.yaml")
    pc, pn = packaged.controller, packaged.controller.nmpc
    assert pc.model.halfshaft_stiffness > 0.0 and pc.model.backlash_half > 0.0
    assert pn.lash_rate_weight > 0.0  # without it, chatter across the lash
    assert pn.iterations == 1 and pn.prepare_iterations > 0 and pn.prepare
    assert pc.flank_hold.enabled and packaged.mass_estimation.enabled
    assert packaged.mass_estimation.cautious
    assert rigid.controller.model.halfshaft_stiffness == 0.0
    assert not rigid.controller.flank_hold.enabled and not rigid.mass_estimation.enabled
    assert rigid.controller.nmpc.prepare_iterations == 0
    assert rigid.controller.nmpc.delay_s is not None and pn.delay_s is not None
    assert rigid.controller.nmpc.delay_s > pn.delay_s  # the take-up the rigid model lacks
    rn = robust.controller.nmpc
    assert (rn.iterations, rn.prepare_iterations) == (1 + pn.prepare_iterations, 0)
    assert replace(robust.controller, nmpc=pn) == pc
    for cfg in (rigid, robust):
        assert cfg.safety == packaged.safety and cfg.controller.kind == "nmpc"
        assert cfg.controller.nmpc.q_speed == 0.0


def test_realtime_section_loads(tmp_path: Path) -> None:
    path = tmp_path / "rt.yaml"
    path.write_text("realtime: {policy: fifo, priority: 45, cpus: [1], lock_memory: true}\n")
    rt = load_config(path).realtime
    assert (rt.policy, rt.priority, rt.cpus, rt.lock_memory) == ("fifo", 45, (1,), True)


@pytest.mark.parametrize(("text", "key", "expected"), [
    ("bus:\n  interfase: socketcan\n", "bus.interfase", "one of the keys"),
    ("bus:\n  interface: pcan\n", "bus.interface", "one of 'virtual', 'socketcan'"),
    ("safety:\n  corr_max_nm: fast\n", "safety.corr_max_nm", "a number"),
    ("safety:\n  corr_max_nm: 99\n", "safety.corr_max_nm", "a value <= 30.0"),
    ("loop:\n  time_scale: -1\n", "loop.time_scale", "a value >= 0.01"),
    ("route:\n  min_satellites: 2.5\n", "route.min_satellites", "an integer"),
    ("safety:\n  speed_min_kmh: 70\n", "safety.speed_min_kmh", "below safety.speed_max_kmh"),
    ("- just\n- a list\n", "", "a mapping"),
    ("realtime:\n  policy: batch\n", "realtime.policy", "one of 'fifo', 'rr', 'other'"),
    ("realtime:\n  priority: 1\n", "realtime.priority", "a value >= 2"),
    ("realtime:\n  priority: 100\n", "realtime.priority", "a value <= 99"),
    ("realtime:\n  cpus: 1\n", "realtime.cpus", "a list"),
    ("realtime:\n  cpus: [0, -1]\n", "realtime.cpus[1]", "a value >= 0"),
    ("realtime:\n  lock_memory: yes please\n", "realtime.lock_memory", "true or false"),
    ("realtime:\n  switch_interval_ms: 0\n", "realtime.switch_interval_ms", "a value >= 0.1"),
])
def test_errors_name_file_key_and_expectation(tmp_path: Path, text: str, key: str,
                                              expected: str) -> None:
    path = tmp_path / "cfg.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert err.value.key == key
    assert str(path) in str(err.value) and expected in str(err.value)


def test_syntax_error_and_missing_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("bus: [unclosed\n")
    with pytest.raises(ConfigError, match="valid YAML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="readable file"):
        load_config(tmp_path / "missing.yaml")


def test_check_config_exit_codes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    passive = tmp_path / "passive.yaml"
    passive.write_text("controller:\n  kind: passive\n")
    assert main(["check-config", str(passive)]) == 0
    assert capsys.readouterr().out.startswith("OK")
    bad = tmp_path / "bad.yaml"
    bad.write_text("logging:\n  level: loud\n")
    assert main(["check-config", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "logging.level" in err[0] and str(bad) in err[0]


def test_console_script_exit_code(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("loop: {time_scale: zero}\n")
    proc = subprocess.run([sys.executable, "-m", "gateway.cli", "check-config", str(bad)],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and "loop.time_scale" in proc.stderr
