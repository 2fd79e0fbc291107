"""``nfdrive config show`` and ``nfdrive config schema``: the effective config reads back to the
same config, and the derived JSON Schema accepts every shipped config and refuses bad ones."""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from pathlib import Path
from typing import Any

import jsonschema
import pytest

from nfdrive.cli import HIDDEN, main
from nfdrive.kinds.planar import PlanarConfig
from nfdrive.runtime.config import Config, load_any_config, parse_config

from .daemon_helpers import acl_config, free_port

REPO = Path(__file__).resolve().parents[1]
SHIPPED = sorted((REPO / "configs").glob("*.toml"))


def show(capsys: pytest.CaptureFixture[str], *args: str) -> str:
    assert main(["config", "show", *args]) == 0
    return capsys.readouterr().out


def same_config(a: Config, b: Config) -> None:
    """Equal in every parsed value (not in where the text came from)."""
    assert dataclasses.replace(a, source="", text="") == dataclasses.replace(b, source="", text="")


def schema(capsys: pytest.CaptureFixture[str]) -> dict[str, Any]:
    assert main(["config", "schema"]) == 0
    loaded: dict[str, Any] = json.loads(capsys.readouterr().out)
    jsonschema.Draft202012Validator.check_schema(loaded)
    return loaded


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_show_reads_back_to_the_same_config(
    path: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    text = show(capsys, str(path))
    shown = parse_config(text, name="shown.toml", base_dir=tmp_path)
    same_config(shown, load_any_config(path))
    # Every default filled in: the shown text names every key the config's dataclasses have.
    table = tomllib.loads(text)
    assert set(table["service"]) == {f.name for f in dataclasses.fields(shown.service)}
    assert set(table["log"]) >= {"queue_size"}


def test_show_of_the_embedded_default(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    text = show(capsys)
    assert text.startswith("# nfdrive config show: <embedded default>")
    same_config(parse_config(text, name="x", base_dir=tmp_path), load_any_config(None))


def test_show_hides_the_password_unless_asked(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    config = acl_config(tmp_path, f"tcp/127.0.0.1:{free_port()}")
    hidden = show(capsys, str(config))
    assert "r1-secret" not in hidden
    assert tomllib.loads(hidden)["zenoh"]["password"] == HIDDEN
    shown = show(capsys, str(config), "--show-secrets")
    same_config(parse_config(shown, name="x", base_dir=tmp_path), load_any_config(config))


def test_schema_accepts_every_shipped_config(capsys: pytest.CaptureFixture[str]) -> None:
    validator = jsonschema.Draft202012Validator(schema(capsys))
    for path in SHIPPED:
        table = tomllib.loads(path.read_text())
        errors = [e.message for e in validator.iter_errors(table)]
        assert not errors, (path.name, errors)


@pytest.mark.parametrize(
    ("change", "why"),
    [
        (lambda t: t["service"].update(rate_hz="fast"), "a string for a number"),
        (lambda t: t["robot"].update(wheels=4), "an unknown key"),
        (lambda t: t["robot"].pop("radius_m"), "a missing required key"),
        (lambda t: t["driver"].update(name="warp"), "an unknown driver"),
        (lambda t: t["driver"]["sim"].update(beams=360.5), "a float for an integer"),
        (lambda t: t["zenoh"].update(mode="satellite"), "a value outside the enum"),
        (lambda t: t.update(arm_controller={}), "an unknown table"),
    ],
)
def test_schema_refuses_a_bad_config(
    change: Any, why: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    validator = jsonschema.Draft202012Validator(schema(capsys))
    table = tomllib.loads(show(capsys, str(REPO / "configs" / "indoor.toml")))
    assert validator.is_valid(table)
    change(table)
    assert not validator.is_valid(table), why


def test_the_shipped_jackal_config_runs_plus_and_reaches_its_goal(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from nfdrive.control.planar_plus import PlanarPlusController
    from nfdrive.control.recovery import RecoveringController
    from nfdrive.control.scan_filter import ScanFilteringController
    from nfdrive.runtime.clock import VirtualClock
    from nfdrive.runtime.service import Service

    path = REPO / "configs" / "jackal_plus.toml"
    config = load_any_config(path)
    assert isinstance(config, PlanarConfig)
    assert config.plus is not None
    # The tuned variant: plus behind the scan filter, inside the recovery.
    controller = Service(config, VirtualClock()).controller
    assert isinstance(controller, RecoveringController)
    assert isinstance(controller.inner, ScanFilteringController)
    assert isinstance(controller.inner.inner, PlanarPlusController)
    # A Jackal: 0.508 x 0.430 m inside the disk, 2 m/s at most.
    assert config.robot.radius_m >= math.hypot(0.508 / 2, 0.430 / 2)
    assert config.robot.max_linear_mps == 2.0
    # About 16 s of simulated time through the clutter arena, on the virtual clock.
    assert main(["sim", str(path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["outcome"] == "reached"
    assert summary["min_clearance_m"] > 0.0
