"""The rig's command-line surface of issue 9: --preset, --mpc-latency-ms, show --surface."""
import argparse
import json

import pytest

from actors.sim import presets
from deploy import controllers, options
from deploy.cli import build_parser, main


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("command", ["sim", "collect", "run", "bench sim"])
def test_real_is_the_default_preset_of_every_rig_command(command):
    argv = command.split() + (["--out", "x"] if command == "collect" else [])
    args = build_parser().parse_args(argv)
    assert args.preset == "real"
    assert options.rig_config(args) == presets.REAL


def test_flags_and_files_override_the_preset(tmp_path):
    f = tmp_path / "rig.json"
    f.write_text(json.dumps({"backlash_deg": 0.0, "surface_deg": 0.3}))
    args = build_parser().parse_args(["sim", "--preset", "nominal", "--rig-config", str(f), "--surface", "0.5"])
    cfg = options.rig_config(args)
    assert cfg.surface_deg == 0.5 and cfg.backlash_deg == 0.0 and cfg.tilt_offset_deg == presets.NOMINAL.tilt_offset_deg
    args = build_parser().parse_args(["sim", "--rig-config", str(f)])
    cfg = options.rig_config(args)
    assert cfg.backlash_deg == 0.0 and cfg.tilt_offset_deg == presets.REAL.tilt_offset_deg


def test_sim_runs_both_presets_and_they_differ(capsys):
    results = {}
    for preset in ("nominal", "real"):
        code, out, _ = run(capsys, "sim", "--layout", "test", "--episodes", "1", "--timeout", "3", "--json", "--preset", preset)
        assert code == 0
        results[preset] = json.loads(out)["episodes"][0]
    assert results["nominal"] != results["real"]


@pytest.mark.parametrize("text, value", [("46,32", (46.0, 32.0)), ("20", (20.0, 0.0)), ("0", (0.0, 0.0))])
def test_mpc_latency_parses_mean_and_std(text, value):
    assert controllers.latency_ms(text) == value


@pytest.mark.parametrize("text", ["fast", "-3", "1,2,3", "46,-1", ""])
def test_bad_mpc_latency_is_refused_with_the_expected_form(text):
    with pytest.raises(argparse.ArgumentTypeError, match="MEAN,STD"):
        controllers.latency_ms(text)


def test_mpc_latency_with_ideal_timing_is_refused(capsys):
    code, _, err = run(capsys, "sim", "--layout", "test", "--controller", "mpc", "--mpc-timing", "ideal",
                       "--mpc-latency-ms", "46,32", "--episodes", "1")
    assert code == 2 and "realistic timing" in err and "--mpc-latency-ms" in err


def test_unknown_preset_is_refused(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["sim", "--preset", "harder"])
    assert "invalid choice: 'harder'" in capsys.readouterr().err


def test_show_draws_the_surface(capsys, tmp_path):
    png = tmp_path / "surface.png"
    code, out, _ = run(capsys, "show", "--layout", "test", "--surface", "--out", str(png))
    assert code == 0 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    plain = tmp_path / "plain.png"
    assert run(capsys, "show", "--layout", "test", "--out", str(plain))[0] == 0
    assert plain.read_bytes() != png.read_bytes()
