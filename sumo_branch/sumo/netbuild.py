"""Rebuild (or check) the shipped SUMO networks from their committed sources.

Each network lives in ``networks/<name>/`` with its committed build ``<name>.net.xml`` and
one configuration it is built from:

- ``<name>.netccfg``: netconvert, from plain XML (``merge``, ``intersection``,
  ``traffic_light``: ``<name>.nod.xml``, ``.edg.xml``, ``.con.xml``, ``.tll.xml``) or from
  an OpenStreetMap file (``osm``: ``osm.osm.xml``, written by hand);
- ``<name>.netgcfg``: netgenerate (``grid``, ``grid_flows``: generated grids, no other
  source).

Usage::

    python -m sumo_branch.sumo.netbuild [NAME ...]          # rebuild in place
    python -m sumo_branch.sumo.netbuild --check [NAME ...]  # rebuild to a temp dir, compare

``--check`` compares the geometry (:func:`sumo_branch.sumo.geometry.network_summary`, lengths
within 1e-3 m), not the bytes, and exits with status 1 listing the differences.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

from sumo_branch.sumo.binaries import SumoNotFoundError, find_binary, sumo_home
from sumo_branch.sumo.geometry import network_summary, summary_differences

__all__ = [
    "NETWORKS_DIR",
    "NETWORK_NAMES",
    "NetworkBuildError",
    "build_network",
    "check_network",
    "find_netconvert",
    "main",
    "network_path",
]

#: Directory holding one sub-directory per shipped network.
NETWORKS_DIR: Path = Path(__file__).resolve().parents[2] / "networks"

#: Names of the shipped networks.
NETWORK_NAMES: tuple[str, ...] = (
    "merge",
    "intersection",
    "intersection_two_way",
    "traffic_light",
    "grid",
    "grid_flows",
    "osm",
)

#: Configuration suffix -> the SUMO tool that reads it.
_TOOLS: dict[str, str] = {".netccfg": "netconvert", ".netgcfg": "netgenerate"}

#: netconvert's header comment carries a wall-clock time stamp; it is removed so that
#: rebuilding an unchanged network gives a byte-identical file.
_TIMESTAMP_RE = re.compile(r"^(<!-- generated) on \S+ (by )", re.MULTILINE)

#: Upper bound on one netconvert / netgenerate run [s].
_NETCONVERT_TIMEOUT_S = 60.0


class NetworkBuildError(RuntimeError):
    """netconvert could not be found or failed; the message carries its output."""


def network_path(name: str, networks_dir: Path | None = None) -> Path:
    """Path of the committed ``<name>.net.xml``.

    Args:
        name: Network name, one of :data:`NETWORK_NAMES`.
        networks_dir: Directory of the networks; defaults to :data:`NETWORKS_DIR`.

    Returns:
        The path (whether or not the file exists).
    """
    return (networks_dir or NETWORKS_DIR) / name / f"{name}.net.xml"


def find_netconvert() -> Path:
    """Locates the netconvert binary of the installed eclipse-sumo package.

    The package's own binary (``sumo.SUMO_HOME/bin/netconvert``) is preferred so the
    build uses the pinned SUMO release; ``netconvert`` on ``PATH`` is the fallback (with
    eclipse-sumo that is a Python wrapper script calling the same binary).

    Returns:
        Path to netconvert.

    Raises:
        NetworkBuildError: If no netconvert is found.
    """
    try:
        return find_binary("netconvert")
    except SumoNotFoundError as exc:
        raise NetworkBuildError(str(exc)) from exc


def _netconvert_env() -> dict[str, str]:
    """Environment for netconvert, with SUMO_HOME set as the eclipse-sumo wrapper does."""
    env = dict(os.environ)
    home = sumo_home()
    if home is not None:
        env.setdefault("SUMO_HOME", str(home))
    return env


def build_network(name: str, out_dir: Path | None = None) -> Path:
    """Builds ``networks/<name>/<name>.net.xml`` from its configuration.

    ``<name>.netccfg`` is run by netconvert, ``<name>.netgcfg`` by netgenerate.

    Args:
        name: Network name, one of :data:`NETWORK_NAMES`.
        out_dir: Directory to write ``<name>.net.xml`` into; ``None`` rebuilds in place.

    Returns:
        Path of the written network file.

    Raises:
        ValueError: If ``name`` is not a shipped network.
        NetworkBuildError: If the tool is missing, fails or writes no file.
    """
    if name not in NETWORK_NAMES:
        raise ValueError(f"unknown network {name!r}; expected one of {', '.join(NETWORK_NAMES)}")
    source_dir = NETWORKS_DIR / name
    configs = [source_dir / f"{name}{suffix}" for suffix in _TOOLS]
    found = [config for config in configs if config.is_file()]
    if len(found) != 1:
        shown = " or ".join(str(c) for c in configs)
        what = "not found" if not found else "ambiguous (both exist)"
        raise NetworkBuildError(f"network configuration {what}: {shown}")
    config = found[0]
    tool = _TOOLS[config.suffix]
    if out_dir is None:
        output = network_path(name)
    else:
        out_dir = Path(out_dir).resolve()
        out_dir.mkdir(parents=True, exist_ok=True)
        output = out_dir / f"{name}.net.xml"
    binary = find_netconvert() if tool == "netconvert" else _find_tool(tool)
    command = [str(binary), "-c", config.name]
    if out_dir is not None:
        # In place, the configuration's relative output path is used so that no absolute
        # path ends up in the header of the committed file.
        command += ["--output-file", str(output)]
    try:
        result = subprocess.run(
            command,
            cwd=source_dir,
            env=_netconvert_env(),
            capture_output=True,
            text=True,
            timeout=_NETCONVERT_TIMEOUT_S,
            check=False,
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise NetworkBuildError(f"{tool} for {name!r} could not run: {exc}") from exc
    if result.returncode != 0 or not output.is_file():
        details = result.stderr.strip() or result.stdout.strip() or "(no output)"
        raise NetworkBuildError(
            f"{tool} failed for {name!r} (exit code {result.returncode}):\n{details}"
        )
    text = output.read_text(encoding="utf-8")
    stripped = _TIMESTAMP_RE.sub(r"\1 \2", text, count=1)
    if stripped != text:
        output.write_text(stripped, encoding="utf-8")
    return output


def _find_tool(name: str) -> Path:
    try:
        return find_binary(name)
    except SumoNotFoundError as exc:
        raise NetworkBuildError(str(exc)) from exc


def check_network(name: str, tmp_dir: Path) -> list[str]:
    """Rebuilds a network into ``tmp_dir`` and compares it with the committed one.

    Args:
        name: Network name, one of :data:`NETWORK_NAMES`.
        tmp_dir: Scratch directory for the rebuild.

    Returns:
        Difference messages prefixed with the network name; empty if they agree.

    Raises:
        NetworkBuildError: If the rebuild fails.
    """
    committed = network_path(name)
    if not committed.is_file():
        return [f"{name}: committed network {committed} is missing"]
    rebuilt = build_network(name, tmp_dir)
    return [
        f"{name}: {diff}"
        for diff in summary_differences(network_summary(committed), network_summary(rebuilt))
    ]


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point: rebuild or check the shipped networks.

    Args:
        argv: Arguments without the program name; defaults to ``sys.argv[1:]``.

    Returns:
        Exit status: 0 on success, 1 on differences (``--check``) or build failure.
    """
    parser = argparse.ArgumentParser(
        prog="python -m sumo_branch.sumo.netbuild",
        description="Rebuild the shipped SUMO networks with netconvert / netgenerate, or "
        "check that the "
        "committed ones match their sources.",
    )
    parser.add_argument(
        "names",
        nargs="*",
        metavar="NAME",
        help=f"networks to process (default: all of {', '.join(NETWORK_NAMES)})",
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="build into a temporary directory and compare with the committed "
        "networks instead of overwriting them",
    )
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    unknown = [name for name in args.names if name not in NETWORK_NAMES]
    if unknown:
        parser.error(
            f"unknown network(s) {', '.join(unknown)}; choose from {', '.join(NETWORK_NAMES)}"
        )
    names: list[str] = list(dict.fromkeys(args.names)) or list(NETWORK_NAMES)

    try:
        if args.check:
            differences: list[str] = []
            with tempfile.TemporaryDirectory(prefix="sumo_branch_netcheck_") as tmp:
                for name in names:
                    differences.extend(check_network(name, Path(tmp) / name))
            if differences:
                print(
                    "Committed networks differ from a rebuild of their sources "
                    "(run `python -m sumo_branch.sumo.netbuild` and commit):",
                    file=sys.stderr,
                )
                for diff in differences:
                    print(f"  {diff}", file=sys.stderr)
                return 1
            print(f"OK: {', '.join(names)} match their sources")
            return 0
        for name in names:
            print(f"built {build_network(name)}")
        return 0
    except NetworkBuildError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
