"""check-config as a preflight: every bad input of issue 14 is one line, names file and key, exit 2;
relative paths resolve from the service's working directory (or --workdir), which it names."""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml

from colpred_daemon.cli import DEFAULT_WORKDIR, main
from colpred_daemon.config.url import parse_url

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def workdir(tmp_path, tiny_model, monkeypatch):
    """A service-like working directory with the model at the relative path models/m."""
    wd = tmp_path / "srv"
    (wd / "models").mkdir(parents=True)
    shutil.copytree(tiny_model, wd / "models" / "m")
    monkeypatch.chdir(tmp_path)  # the caller's directory is not the service's
    return wd


def _write(wd: Path, text: str) -> Path:
    p = wd.parent / "mission.yaml"
    p.write_text(text)
    return p


def _mission(wd: Path, **sections) -> Path:
    raw = {"model": {"path": "models/m", "device": "cpu"}, "recording": {"path": "rec.mcap"},
           "control": {"enabled": False}}
    for k, v in sections.items():
        raw[k] = {**raw.get(k, {}), **v}
    return _write(wd, yaml.safe_dump(raw))


def _check(capsys, p: Path, *args: str) -> tuple[int, str]:
    code = main(["check-config", str(p), *args])
    out = capsys.readouterr()
    return code, (out.err if code else out.out).strip()


@pytest.mark.parametrize("case, key", [
    ("truncated_onnx", "model.path"),
    ("device_gpu", "model.device"),
    ("replay_speed", "source.replay_speed"),
    ("url", "connection.url"),
    ("duplicate", "connection.url"),
    ("empty", "<root>"),
    ("radius", "nmpc.drone_radius"),
    ("rate", "connection.telemetry_hz"),
    ("nmpc_rate", "nmpc.rate_hz"),
])
def test_bad_input_is_one_line_naming_file_and_key_exit_2(capsys, workdir, case, key):
    if case == "truncated_onnx":
        onnx = workdir / "models" / "m" / "encoder.onnx"
        onnx.write_bytes(onnx.read_bytes()[:2000])
        p = _mission(workdir)
    elif case == "device_gpu":
        p = _mission(workdir, model={"device": "gpu"})
    elif case == "replay_speed":
        p = _mission(workdir, source={"camera": "replay", "pose": "replay",
                                      "replay_path": "x.mcap", "replay_speed": -1})
    elif case == "url":
        p = _mission(workdir, connection={"url": "udpin://::::"})
    elif case == "duplicate":
        p = _write(workdir, "connection:\n  url: udpin://0.0.0.0:14540\n"
                   "  url: udpin://0.0.0.0:14550\n")
    elif case == "empty":
        p = _write(workdir, "# nothing but a comment\n")
    elif case == "radius":
        p = _mission(workdir, nmpc={"drone_radius": 0.4})
    elif case == "rate":
        p = _mission(workdir, connection={"telemetry_hz": 0})
    else:
        p = _mission(workdir, nmpc={"rate_hz": -100})
    code, err = _check(capsys, p, "--workdir", str(workdir))
    assert code == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert f"{p}: {key}:" in err, err


def test_relative_paths_resolve_from_the_workdir_and_it_says_which(capsys, workdir, tmp_path):
    p = _mission(workdir)
    code, out = _check(capsys, p, "--workdir", str(workdir))
    assert code == 0 and f"paths from {workdir}" in out and str(workdir / "models" / "m") in out
    # from the caller's directory (tmp_path) models/m does not exist: the service would fail too
    code, err = _check(capsys, p, "--workdir", str(tmp_path))
    assert code == 2 and f"{p}: model.path:" in err and "not found" in err
    # no --workdir: the unit's WorkingDirectory, named in the error when it is missing here
    if not Path(DEFAULT_WORKDIR).is_dir():
        code, err = _check(capsys, p)
        assert code == 2 and DEFAULT_WORKDIR in err and "--workdir" in err


def test_unit_working_directory_is_the_default():
    unit = (ROOT / "systemd" / "colpred-daemon.service").read_text()
    assert f"WorkingDirectory={DEFAULT_WORKDIR}\n" in unit


@pytest.mark.parametrize("url", ["udpin://::::", "udpin://0.0.0.0", "udpin://0.0.0.0:0",
                                 "udpin://0.0.0.0:70000", "udpin://bad host:14540", "http://x:1",
                                 "serial://dev/ttyACM0:57600", "serial:///dev/ttyACM0:fast",
                                 "udpout://:14540", "tcpout://1.2.3:5760"])
def test_bad_urls(url):
    with pytest.raises(ValueError):
        parse_url(url)


def test_good_urls():
    assert parse_url("udpin://0.0.0.0:14540").listens
    assert parse_url("udp://:14540").host == "0.0.0.0"
    assert parse_url("tcp://localhost:5760").scheme == "tcpout"
    s = parse_url("serial:///dev/ttyACM0:921600")
    assert (s.device, s.baud) == ("/dev/ttyACM0", 921600)


def test_help_lists_subcommands_and_exit_codes(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    out = capsys.readouterr().out
    assert e.value.code == 0
    for word in ("check-config", "ctl", "--dry-run", "exit codes", "0  success", "1  runtime",
                 "2  bad input"):
        assert word in out
