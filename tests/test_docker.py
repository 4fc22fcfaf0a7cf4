"""The container files, checked statically (no container engine runs here): the compose
file parses and every command is a valid flmpc invocation; the image is slim and non-root."""

from __future__ import annotations

import json
import re
from pathlib import Path

import yaml

from mission.cli import build_parser

DOCKER = Path(__file__).resolve().parents[1] / "docker"


def test_that_every_compose_command_is_a_valid_flmpc_invocation() -> None:
    compose = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    assert set(compose["services"]) == {"sitl", "offboard"}
    parser = build_parser()
    for name, service in compose["services"].items():
        assert service["entrypoint"] == ["flmpc"], name
        args = parser.parse_args(service["command"])
        assert args.command == name


def test_that_the_image_runs_flmpc_offboard_as_a_non_root_user() -> None:
    text = (DOCKER / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.11-slim$", text, re.MULTILINE)
    user = re.findall(r"^USER (\S+)$", text, re.MULTILINE)
    assert user and user[-1] not in ("root", "0")
    entrypoint = json.loads(re.search(r"^ENTRYPOINT (.+)$", text, re.MULTILINE).group(1))
    cmd = json.loads(re.search(r"^CMD (.+)$", text, re.MULTILINE).group(1))
    assert entrypoint == ["flmpc", "offboard"]
    args = build_parser().parse_args([*entrypoint[1:], *cmd])
    assert args.command == "offboard" and args.connect.startswith("udpin://")
