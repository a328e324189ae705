"""What the ``jaxident`` subcommands share: argparse value types, common options,
and the checks of the files and directories a user names.

Every file a user names goes through one of `read_json_file`, `output_dir` or
`existing_dir`: a missing, unreadable or malformed file becomes a `UsageError`
(one line naming the option, the file and the fix; `jaxident.cli.main` prints
it and exits with code 2), never a traceback.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

from jaxident.plants.factory import PLANTS


class UsageError(ValueError):
    """A command-line input the user must fix; the message says how."""


def positive_int(s: str) -> int:
    """An integer > 0, or an argparse error naming the value."""
    v = int(s)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {s}")
    return v


def positive_float(s: str) -> float:
    """A float > 0, or an argparse error naming the value."""
    v = float(s)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {s}")
    return v


def add_plant(p: argparse.ArgumentParser, default: str = "analytic") -> None:
    """``--plant {analytic,mjx}``."""
    p.add_argument(
        "--plant",
        choices=list(PLANTS),
        default=default,
        help="plant to run on (default: %(default)s; analytic is the paper's kinetostatic model)",
    )


def add_physics(p: argparse.ArgumentParser) -> None:
    """``--physics {default,wide}`` (`jaxident.physics.PHYSICS`, docs/ALGORITHM.md §3.1)."""
    from jaxident.physics import PHYSICS

    p.add_argument(
        "--physics",
        choices=list(PHYSICS),
        default="default",
        help="per-trial physics of the object and the sensors (default: %(default)s, the "
        "plant's own values; 'wide' draws friction, compliance, noise, biases, line contact "
        "and backlash per trial from wide ranges, docs/ALGORITHM.md §3.1)",
    )


def add_robot(p: argparse.ArgumentParser) -> None:
    """``--robot PATH --rod-site NAME --surface-site NAME`` (README, "Your robot")."""
    p.add_argument(
        "--robot",
        type=Path,
        default=None,
        help="robot MJCF for --plant mjx (default: the packaged PR2-like robot)",
    )
    p.add_argument("--rod-site", default=None, help="end-effector site of the rod arm")
    p.add_argument("--surface-site", default=None, help="end-effector site of the surface arm")


def robot_file(path: Path | None, option: str = "--robot") -> Path | None:
    """A robot MJCF the user named: it must be a readable file (None passes)."""
    if path is None:
        return None
    path = Path(path)
    fix = f"give {option} the path of a MuJoCo XML file"
    if not path.exists():
        raise UsageError(f"{option} {path}: no such file; {fix}")
    if path.is_dir():
        raise UsageError(f"{option} {path}: is a directory; {fix}")
    if not os.access(path, os.R_OK):
        raise UsageError(f"{option} {path}: is not readable; {fix}")
    return path


def add_loop(p: argparse.ArgumentParser) -> None:
    """``--loop {paper,safe,robust,tracking}`` and ``--max-force N`` (ALGORITHM.md §2.5–2.6)."""
    from jaxident.scenarios import DEFAULT_LOOP, LOOPS

    # (The help names no preset's loop: reading the preset files here would
    # load gains, and start JAX, on every command line, --help included.)
    p.add_argument(
        "--loop",
        choices=list(LOOPS),
        default=None,
        help="controller loop variant (default: the one the gains' preset file names, "
        f"else '{DEFAULT_LOOP}'; docs/TUNING.md; 'paper' is the paper's ECTS step, 'robust' "
        "also regulates the force in rotation-only runs, 'tracking' also adapts t̂, k̂ only "
        "while the joint moves as commanded)",
    )
    p.add_argument(
        "--max-force",
        type=positive_float,
        default=None,
        metavar="N",
        help="slow the reference motion down as the measured force approaches N newtons "
        "(default: no limit, as in the paper)",
    )


def resolve_loop(loop: str | None, gains: Path | str | None, option: str = "--gains") -> str:
    """The loop to run: ``loop`` if given, else `jaxident.gains_io.loop_for` the gains
    (the one their preset names, else `jaxident.scenarios.DEFAULT_LOOP`).

    Raises:
      UsageError: for a gains file that cannot be read.
    """
    from jaxident import gains_io

    if loop is not None:
        return loop
    try:
        return gains_io.loop_for(gains)
    except (OSError, ValueError) as e:
        raise UsageError(f"{option} {gains}: {e}; give {option} {GAINS_FILE}") from None


def add_limit_stop(p: argparse.ArgumentParser) -> None:
    """``--limit-stop W|off``: the joint-limit slow-down (docs/ALGORITHM.md §2.6);
    default: the plant's (`resolve_limit_stop`)."""

    from jaxident.scenarios import check_limit_stop

    def fraction(text: str) -> float | str:
        if text == LIMIT_STOP_OFF:
            return text
        try:
            return check_limit_stop(float(text))
        except ValueError as e:
            raise argparse.ArgumentTypeError(f"{e}; or '{LIMIT_STOP_OFF}'") from None

    p.add_argument(
        "--limit-stop",
        type=fraction,
        default=None,
        metavar="W|off",
        help="slow the reference motion as a joint it drives comes within W of its range "
        "from a limit, to a stop at 1 %% (default: 0.05 on mjx with the 'safe' and 'robust' "
        "loops, off on the analytic plant, which has no joint limits, and with --loop paper; "
        "'off' turns it off; docs/ALGORITHM.md §2.6)",
    )


LIMIT_STOP_OFF = "off"


def resolve_limit_stop(limit_stop: float | str | None, plant: str, loop: str) -> float | None:
    """The slow-down width to run: ``limit_stop`` if given (None for ``'off'``), else
    the plant's for ``loop`` (`jaxident.plants.factory.default_limit_stop`)."""
    from jaxident.plants.factory import default_limit_stop

    if limit_stop is None:
        return default_limit_stop(plant, loop)
    return None if limit_stop == LIMIT_STOP_OFF else float(limit_stop)


def add_observation(p: argparse.ArgumentParser) -> None:
    """``--observation {paper,robust,paper-in-rotation}``, default: the plant's for
    the loop (docs/ALGORITHM.md §2.8)."""
    from jaxident.scenarios import OBSERVATION_CHOICES

    p.add_argument(
        "--observation",
        choices=list(OBSERVATION_CHOICES),
        default=None,
        help="observation model of the joint-location filter (default: the one that matches "
        "the plant's joint: 'paper', eq. (12), on the analytic plant, whose joint is the "
        "paper's point contact; 'robust' on mjx, whose hinge transmits torque normal to k: "
        "it uses only the torque about k, which a hinge cannot transmit; on mjx with "
        "--loop tracking, the preset's, 'paper-in-rotation': 'paper' in runs that rotate, "
        "'robust' in runs that only translate; docs/ALGORITHM.md §2.8)",
    )


def resolve_observation(observation: str | None, plant: str, loop: str) -> str:
    """The observation model (or rule) to run: ``observation`` if given, else plant
    ``plant``'s for loop ``loop`` (`jaxident.plants.factory.default_observation`)."""
    from jaxident.plants.factory import default_observation

    return observation if observation is not None else default_observation(plant, loop)


def read_json_file(path: Path, option: str, what: str) -> Any:
    """The parsed JSON of a file the user named.

    Args:
      path: the file.
      option: the option that named it (e.g. ``"--gains"``), for the message.
      what: what the file should be (e.g. ``"a gains JSON file such as
        DIR/tuned.json from 'jaxident tune'"``), for the fix.

    Raises:
      UsageError: if the file is missing, a directory, unreadable or not valid JSON.
    """
    path = Path(path)
    fix = f"give {option} {what}"
    if not path.exists():
        raise UsageError(f"{option} {path}: no such file; {fix}")
    if path.is_dir():
        raise UsageError(f"{option} {path}: is a directory, not a file; {fix}")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        reason = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
        raise UsageError(f"{option} {path}: cannot be read ({reason}); {fix}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise UsageError(
            f"{option} {path}: not valid JSON (line {e.lineno}, column {e.colno}: {e.msg}); {fix}"
        ) from None


def output_dir(path: Path, option: str = "--out") -> Path:
    """An output directory the user named, created if missing and checked writable.

    Raises:
      UsageError: if it is a file, cannot be created or is not writable.
    """
    path = Path(path)
    fix = f"give {option} a writable directory (it is created if missing)"
    if path.exists() and not path.is_dir():
        raise UsageError(f"{option} {path}: exists and is not a directory; {fix}")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"{option} {path}: cannot be created ({e.strerror or e}); {fix}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {path}: is not writable; {fix}")
    return path


def existing_dir(path: Path, option: str, what: str) -> Path:
    """A directory the user named that must already exist (e.g. a run to resume).

    Raises:
      UsageError: if it is missing, not a directory or unreadable.
    """
    path = Path(path)
    fix = f"give {option} {what}"
    if not path.exists():
        raise UsageError(f"{option} {path}: no such directory; {fix}")
    if not path.is_dir():
        raise UsageError(f"{option} {path}: is not a directory; {fix}")
    if not os.access(path, os.R_OK | os.X_OK):
        raise UsageError(f"{option} {path}: is not readable; {fix}")
    return path


GAINS_FILE = "a gains JSON file (e.g. DIR/tuned.json written by 'jaxident tune')"
GAINS_HELP = (
    "gains: a preset ('paper', the default, or 'tuned', the shipped gain set of "
    "docs/TUNING.md) or a JSON file (e.g. DIR/tuned.json from 'jaxident tune'; write "
    "./NAME for a file called like a preset)"
)


def gains_file(path: Path | str | None, option: str = "--gains"):
    """The gains a user named: a preset name (`jaxident.presets.NAMES`; None is
    ``paper``) or a gains file, checked at the boundary.

    Raises:
      UsageError: for a file problem or gains the file cannot hold.
    """
    from jaxident import gains_io, presets

    if path is None or str(path) in presets.NAMES:
        try:
            return gains_io.load_preset(presets.PAPER if path is None else str(path))[0]
        except ValueError as e:  # a broken installation
            raise UsageError(f"{option} {path}: {e}") from None
    data = read_json_file(path, option, GAINS_FILE)
    try:
        return gains_io.gains_from_file_data(data)
    except ValueError as e:
        raise UsageError(f"{option} {path}: {e}; give {option} {GAINS_FILE}") from None


def report_rejected(scenario: str, rejected: list[int]) -> None:
    """Say on stderr which draws the plant could not run and were replaced."""
    if rejected:
        shown = ", ".join(map(str, rejected[:20])) + (" …" if len(rejected) > 20 else "")
        print(
            f"  {scenario}: {len(rejected)} unreachable draw(s) replaced by the next ones "
            f"of the seed: {shown}",
            file=sys.stderr,
        )


def plant_from_args(args):
    """The plant and its trial ranges from ``--plant``, ``--control-hz``, ``--sensors``,
    ``--robot``/``--rod-site``/``--surface-site`` and ``--physics``."""
    from jaxident.plants.factory import make_plant

    return make_plant(
        args.plant,
        args.control_hz,
        args.sensors,
        robot_file(args.robot),
        args.rod_site,
        args.surface_site,
        physics=args.physics,
    )
