"""Table III reproduced: a physical-profile sweep beside the paper's physical robot.

Two sweeps of ``mpc4wis experiment`` on the same plant, scenarios and seeds, one with
``--profile simulation`` and one with ``--profile physical``, are read and compared::

    python -m mpc4wis.table_iii SIM_DIR PHYSICAL_DIR [-o table_iii.md]

The report has our physical medians beside our simulation medians and the paper's
physical-robot (Table III) and Gazebo (Table II) medians, and checks the trends the paper
states for its physical runs:

* the Table II trends hold on the physical profile (baseline-1 stops more often than
  baseline-2; every aug-DWA stops less often than baseline-2 and is no slower), where the
  paper's own Table III has ties (rectangle: baseline-2 and two aug-DWA at 2.0) they are
  reported, not hidden;
* every configuration is slower on the physical profile than in simulation (the paper:
  slower recovery from crossings, clutter, a less predictable floor; true of every cell of
  its two tables);
* the trackers keep beating the best aug-DWA (median discontinuities at most a third of
  its, and none where it has fewer than three; median travel time no longer).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mpc4wis.errors import ConfigurationError
from mpc4wis.experiments import format_trends, paper_trends, summarise
from mpc4wis.paper import PAPER_CONFIG_IDS, paper_row
from mpc4wis.robustness import REFERENCE_CONFIGS, at_most_a_third

__all__ = ["ProfileComparison", "compare_profiles", "load_sweep", "main"]

Summary = dict[str, dict[str, dict[str, Any]]]


def load_sweep(path: str | Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """Return the ``meta`` and the run records of a sweep directory's ``results.json``.

    Raises
    ------
    ConfigurationError
        No ``results.json`` there, or not one of ``mpc4wis experiment``.
    """
    file = Path(path) / "results.json"
    try:
        data = json.loads(file.read_text())
        return dict(data["meta"]), list(data["runs"])
    except FileNotFoundError as exc:
        raise ConfigurationError(f"{file}: no results.json; run mpc4wis experiment first") from exc
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigurationError(f"{file}: not a results.json of mpc4wis experiment") from exc


@dataclass(frozen=True)
class ProfileComparison:
    """Our simulation and physical sweeps beside the paper's tables, trends checked.

    Attributes
    ----------
    simulation, physical
        ``{scenario: {config: statistics}}`` of the two sweeps
        (:func:`mpc4wis.experiments.summarise`).
    plant
        The plant both sweeps ran on.
    checks
        ``{"check", "scenario", "config", "values", "ok"}`` per trend checked.
    """

    simulation: Summary
    physical: Summary
    plant: str
    checks: tuple[dict[str, Any], ...]

    @property
    def ok(self) -> bool:
        """True when every check holds."""
        return all(c["ok"] for c in self.checks)

    def to_markdown(self) -> str:
        """Return the table and the checks as Markdown."""
        return _markdown(self)


def _median(summary: Summary, scenario: str, config: str, metric: str) -> float | None:
    stats = summary.get(scenario, {}).get(config)
    if stats is None:
        return None
    value = stats[metric]["median"]
    return None if value is None else float(value)


def _slower_checks(sim: Summary, phys: Summary) -> list[dict[str, Any]]:
    out = []
    for scenario in phys:
        for config in phys[scenario]:
            a = _median(phys, scenario, config, "travel_time_s")
            b = _median(sim, scenario, config, "travel_time_s")
            if a is None or b is None:
                continue
            out.append(
                {
                    "check": "physical slower than simulation",
                    "scenario": scenario,
                    "config": config,
                    "values": (a, b),
                    "ok": a > b,
                }
            )
    return out


def _tracker_checks(phys: Summary) -> list[dict[str, Any]]:
    out = []
    for scenario, configs in phys.items():
        augs = [c for c in REFERENCE_CONFIGS if c in configs]
        trackers = [c for c in configs if c.startswith("mpc-")]
        if not augs:
            continue
        best_disc = min(_median(phys, scenario, c, "discontinuities") or 0.0 for c in augs)
        times = [_median(phys, scenario, c, "travel_time_s") for c in augs]
        best_time = min((t for t in times if t is not None), default=None)
        for config in trackers:
            disc = _median(phys, scenario, config, "discontinuities")
            time_s = _median(phys, scenario, config, "travel_time_s")
            if disc is None or time_s is None or best_time is None:
                continue
            out.append(
                {
                    "check": "tracker beats the best aug-DWA",
                    "scenario": scenario,
                    "config": config,
                    "values": (disc, best_disc, time_s, best_time),
                    "ok": at_most_a_third(disc, best_disc) and time_s <= best_time,
                }
            )
    return out


def compare_profiles(
    simulation: Sequence[dict[str, Any]],
    physical: Sequence[dict[str, Any]],
    plant: str = "kinematic",
) -> ProfileComparison:
    """Compare the records of a simulation-profile and a physical-profile sweep."""
    sim, phys = summarise(simulation), summarise(physical)
    if not phys:
        raise ConfigurationError("physical: the sweep has no runs")
    checks: list[dict[str, Any]] = []
    for trend in paper_trends(phys):
        checks.append(
            {
                "check": f"Table II trend {trend['trend']}",
                "scenario": trend["scenario"],
                "config": f"{trend['left']} vs {trend['right']}",
                "values": tuple(trend["values"]),
                "ok": bool(trend["ok"]),
                "trend": trend,
            }
        )
    checks += _slower_checks(sim, phys)
    checks += _tracker_checks(phys)
    return ProfileComparison(sim, phys, plant, tuple(checks))


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


def _markdown(cmp: ProfileComparison) -> str:
    scenarios = list(cmp.physical)
    configs = list(dict.fromkeys(c for s in scenarios for c in cmp.physical[s]))
    order = [c for c in PAPER_CONFIG_IDS if c in configs] + [
        c for c in configs if c not in PAPER_CONFIG_IDS
    ]
    lines = [
        f"# Table III: the physical profile on the {cmp.plant} plant",
        "",
        "Median discontinuities / median travel time [s]: ours with the physical profile, "
        "ours with the simulation profile in parentheses, the paper's physical robot "
        "(Table III) in brackets and its Gazebo runs (Table II) in braces.",
        "",
        "| config | " + " | ".join(scenarios) + " |",
        "|---|" + "---:|" * len(scenarios),
    ]
    for config in order:
        cells = [config]
        for scenario in scenarios:
            parts = []
            pd = _median(cmp.physical, scenario, config, "discontinuities")
            pt = _median(cmp.physical, scenario, config, "travel_time_s")
            parts.append(f"{_fmt(pd)} / {_fmt(pt)}")
            sd = _median(cmp.simulation, scenario, config, "discontinuities")
            st = _median(cmp.simulation, scenario, config, "travel_time_s")
            if sd is not None or st is not None:
                parts.append(f"({_fmt(sd)} / {_fmt(st)})")
            robot, sim = paper_row(scenario, config, "robot"), paper_row(scenario, config)
            if robot is not None:
                parts.append(f"[{_fmt(robot[1])} / {_fmt(robot[4])}]")
            if sim is not None:
                parts.append(f"{{{_fmt(sim[1])} / {_fmt(sim[4])}}}")
            cells.append(" ".join(parts))
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "## Checks", ""]
    trends = [c["trend"] for c in cmp.checks if "trend" in c]
    if trends:
        lines += ["Table II trends on the physical profile (medians):", "", format_trends(trends)]
    for title in ("physical slower than simulation", "tracker beats the best aug-DWA"):
        items = [c for c in cmp.checks if c["check"] == title]
        if not items:
            continue
        failed = [c for c in items if not c["ok"]]
        lines.append(f"- {title}: {len(items) - len(failed)} of {len(items)} hold")
        for c in failed:
            values = ", ".join(_fmt(v) for v in c["values"])
            lines.append(f"  - fails: {c['scenario']} / {c['config']} ({values})")
    lines.append("")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Compare two sweep directories; print (or write) the report; 1 when a check fails."""
    parser = argparse.ArgumentParser(
        prog="python -m mpc4wis.table_iii", description=__doc__.splitlines()[0]
    )
    parser.add_argument("simulation", type=Path, help="sweep directory, --profile simulation")
    parser.add_argument("physical", type=Path, help="sweep directory, --profile physical")
    parser.add_argument("-o", "--output", type=Path, default=None, help="write the Markdown")
    args = parser.parse_args(argv)
    try:
        meta_sim, sim = load_sweep(args.simulation)
        meta_phys, phys = load_sweep(args.physical)
        profiles = (meta_sim.get("profile"), meta_phys.get("profile"))
        if profiles != ("simulation", "physical"):
            raise ConfigurationError(
                f"expected a simulation-profile sweep and a physical-profile one, got "
                f"profiles {profiles}"
            )
        if meta_sim.get("plant") != meta_phys.get("plant"):
            raise ConfigurationError(
                f"the sweeps ran on different plants ({meta_sim.get('plant')} and "
                f"{meta_phys.get('plant')}); compare profiles on one plant"
            )
        cmp = compare_profiles(sim, phys, str(meta_phys.get("plant")))
    except ConfigurationError as exc:
        print(f"table_iii: error: {exc}", file=sys.stderr)
        return 2
    text = cmp.to_markdown()
    if args.output is None:
        print(text)
    else:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        args.output.write_text(text)
        print(f"wrote {args.output}")
    return 0 if cmp.ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
