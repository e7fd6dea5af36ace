"""The runs and pictures of docs/results.md's "Offset-free MPC" and "Figure 2" sections.

    .venv/bin/python docs/scripts/offset_free.py runs/offset-free        # all runs, then the pictures
    .venv/bin/python docs/scripts/offset_free.py runs/offset-free --table  # tables from summary.json only

Each run is what ``palanquin run SCENARIO --scheme S [--iterations 2] --offset-free on|off``
does (the in-process runner, evidence written by palanquin.evidence.write_run) into
OUT/<scenario>-<scheme>-<on|off>/; the tables are read back from those summary.json files.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

RUNS = [(sc, scheme, of) for sc in ("plate_transport", "narrow_passage", "formation_acquisition")
        for scheme in ("sdmpc", "idmpc") for of in ("off", "on")]


def iterations(scenario: str, scheme: str) -> int | None:
    """n_max as in the paper: 2 for the plate transport (Figure 4), 1 for Figure 2."""
    if scheme != "idmpc":
        return None
    return 1 if scenario == "formation_acquisition" else 2


def run_all(out: Path, only: set[str] | None = None) -> dict:
    from contract.config.scenario import load_scenario
    from palanquin.evidence import com_error, formation_error, write_run
    from palanquin.runner import run

    series = {}
    for sc, scheme, of in RUNS:
        name = f"{sc}-{scheme}-{of}"
        if only and name not in only:
            continue
        scenario = load_scenario(sc)
        fleet = scenario.fleet.with_scheme(scheme, iterations(sc, scheme)).with_offset_free(of == "on")
        result = run(dataclasses.replace(scenario, fleet=fleet))
        write_run(result, out / name)
        series = {"com_error": com_error(result), "formation_error": formation_error(result).max(axis=1)}
        if result.scales is not None:
            series["scale"] = result.scales
        np.savez(out / name / "series.npz", **series)
        print(name, "done", flush=True)


def figure2_variants(out: Path) -> None:
    """formation_acquisition: IDMPC set-ups (all reachable from the fleet file) against SDMPC;
    prints one table row per set-up and keeps the COM-error curves for the picture."""
    from contract.config.scenario import load_scenario
    from palanquin.evidence import com_error
    from palanquin.runner import run

    base = load_scenario("formation_acquisition")
    variants = {
        "sdmpc": ("sdmpc", None, {}, {}),
        "idmpc n_max=1": ("idmpc", 1, {}, {}),
        "idmpc n_max=1, pi 5x stiffer": ("idmpc", 1, {}, {"kp_ns_per_m": 300.0, "ki_n_per_m": 600.0}),
        "idmpc n_max=1, r=200": ("idmpc", 1, {"r": 200.0 * np.eye(2)}, {}),
        "idmpc n_max=4": ("idmpc", 4, {}, {}),
        "idmpc n_max=10": ("idmpc", 10, {}, {}),
        "central": ("central", None, {}, {}),
        "central, r=200": ("central", None, {"r": 200.0 * np.eye(2)}, {}),
        "idmpc n_max=10, r=200": ("idmpc", 10, {"r": 200.0 * np.eye(2)}, {}),
    }
    curves = {}
    for label, (scheme, n_max, idm, pi) in variants.items():
        fleet = base.fleet.with_scheme(scheme, n_max)
        ctrl = fleet.controller
        ctrl = dataclasses.replace(ctrl, idmpc=dataclasses.replace(ctrl.idmpc, **idm),
                                   pi=dataclasses.replace(ctrl.pi, **pi))
        fleet = dataclasses.replace(fleet, controller=ctrl)
        curves[label] = com_error(run(dataclasses.replace(base, fleet=fleet)))
        gap = np.abs(curves[label] - curves["sdmpc"])
        print(f"| {label} | {curves[label][50]:.3f} m | {gap.max():.3f} m at {np.argmax(gap) * 0.2:.1f} s |",
              flush=True)
    np.savez(out / "figure2.npz", **curves)


ROWS = [
    ("formation error RMS, whole run", lambda s: f"{s['formation_error_rms_m']:.4f} m"),
    ("formation error RMS / peak while scaled", lambda s: (
        "—" if s["formation_error_scaled"]["rms_m"] is None else
        f"{s['formation_error_scaled']['rms_m']:.4f} / {s['formation_error_scaled']['peak_m']:.3f} m")),
    ("formation error peak, whole run", lambda s: f"{s['formation_error_peak_m']:.3f} m"),
    ("COM tracking error RMS", lambda s: f"{s['com_error_rms_m']:.3f} m"),
    ("time to goal (COM within 5 cm)", lambda s: (
        "—" if s["time_to_goal_s"] is None else f"{s['time_to_goal_s']:.1f} s")),
    ("acceleration RMS, run / until goal", lambda s: (
        f"{s['acceleration_rms_m_s2']['run']:.3f} / {s['acceleration_rms_m_s2']['until_goal']:.3f} m/s²")),
    ("jerk RMS, run / until goal", lambda s: (
        f"{s['jerk_rms_m_s3']['run']:.3f} / {s['jerk_rms_m_s3']['until_goal']:.3f} m/s³")),
    ("slip (plate vs. carrying formation)", lambda s: (
        "—" if not s["plate"] else f"{1e3 * s['plate']['max_slip_m']:.1f} mm")),
    ("contact sliding", lambda s: "—" if not s["plate"] else f"{s['plate']['max_contact_sliding_m']:.2f} m"),
    ("plate delivered (goal error)", lambda s: "—" if not s["plate"] else (
        f"{'yes' if s['plate']['delivered'] else 'NO'} ({1e3 * s['plate']['goal_error_m']:.1f} mm)")),
    ("collisions / fallbacks / bound violations", lambda s: (
        f"{s['collisions']['total']} / {s['fallbacks']} / {max(s['constraint_violation'].values()):.0e}")),
    ("COM path length / replans / smallest scale", lambda s: (
        f"{s['path_length_m']:.2f} m / {s['replans']} / {s['min_formation_scale']:.2f}")),
    ("QP solve median", lambda s: f"{s['solve_time_us']['median']:.0f} µs"),
]


def tables(out: Path) -> str:
    lines = []
    for sc in ("plate_transport", "narrow_passage", "formation_acquisition"):
        cols = [(scheme, of) for scheme in ("sdmpc", "idmpc") for of in ("off", "on")]
        cols = [c for c in cols if (out / f"{sc}-{c[0]}-{c[1]}" / "summary.json").exists()]
        summaries = [json.loads((out / f"{sc}-{scheme}-{of}" / "summary.json").read_text())
                     for scheme, of in cols]
        n_max = iterations(sc, "idmpc")
        heads = [f"{'SDMPC' if s == 'sdmpc' else f'IDMPC n_max = {n_max}'}, estimate {of}" for s, of in cols]
        lines += [f"**{sc}**", "", "| | " + " | ".join(heads) + " |", "| --- |" + " --- |" * len(cols)]
        for label, fmt in ROWS:
            lines.append(f"| {label} | " + " | ".join(fmt(s) for s in summaries) + " |")
        lines.append("")
    return "\n".join(lines)


def pictures(out: Path, img: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ts = 0.2
    needed = ("sdmpc-off", "sdmpc-on", "idmpc-off")
    drawn = [sc for sc in ("plate_transport", "narrow_passage")
             if all((out / f"{sc}-{k}" / "series.npz").exists() for k in needed)]
    if not drawn:
        return
    fig, axes = plt.subplots(len(drawn), 1, figsize=(9, 3.4 * len(drawn)), sharex=True, squeeze=False)
    for ax, sc in zip(axes[:, 0], drawn, strict=True):
        styles = {"sdmpc-off": ("C0", ":"), "sdmpc-on": ("C0", "-"),
                  "idmpc-off": ("C1", ":"), "idmpc-on": ("C1", "-")}
        for key, (color, ls) in styles.items():
            if not (out / f"{sc}-{key}" / "series.npz").exists():
                continue
            e = np.load(out / f"{sc}-{key}" / "series.npz")["formation_error"]
            scheme, of = key.split("-")
            ax.plot(np.arange(e.size) * ts, e, color=color, ls=ls, lw=1.2,
                    label=f"{scheme.upper()}, estimate {of}")
        scale = np.load(out / f"{sc}-sdmpc-on" / "series.npz")["scale"]
        twin = ax.twinx()
        twin.plot(np.arange(scale.size) * ts, scale, color="0.6", lw=0.8)
        twin.set_ylabel("scale (grey, SDMPC on)")
        twin.set_ylim(0.0, 1.05)
        ax.set(ylabel="largest formation error [m]", title=f"{sc}: formation error, estimate on / off")
        ax.legend(fontsize=8, loc="upper right")
    axes[-1, 0].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(img / "offset-free-formation-error.png", dpi=110)
    plt.close(fig)

    if (out / "figure2.npz").exists():
        curves = np.load(out / "figure2.npz")
        fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4))
        t = np.arange(curves["sdmpc"].size) * ts
        for m, label in enumerate(curves.files):
            lw = 1.8 if label in ("sdmpc", "idmpc n_max=1") else 0.9
            ax.plot(t, curves[label], color=f"C{m}", lw=lw, label=label)
            if label != "sdmpc":
                bx.plot(t, curves[label] - curves["sdmpc"], color=f"C{m}", lw=lw, label=label)
        bx.axhspan(-0.05, 0.05, color="0.9")
        ax.set(xlabel="t [s]", ylabel="COM error [m]", title="formation_acquisition (Figure 2)", xlim=(0, 20))
        bx.set(xlabel="t [s]", ylabel="COM error minus SDMPC's [m]", title="gap to SDMPC (grey: ±5 cm)",
               xlim=(0, 20))
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(img / "figure2-variants.png", dpi=110)
        plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path)
    p.add_argument("--table", action="store_true", help="only print the tables from the runs' summary.json")
    p.add_argument("--only", nargs="*", help="run only these (scenario-scheme-on|off)")
    p.add_argument("--figure2", action="store_true", help="also run the Figure 2 variants")
    p.add_argument("--pictures", action="store_true", help="only draw the pictures from the runs' series")
    args = p.parse_args()
    if args.pictures:
        pictures(args.out, Path(__file__).resolve().parents[1] / "img")
    elif not args.table:
        run_all(args.out, set(args.only) if args.only else None)
        if args.figure2 or not args.only:
            figure2_variants(args.out)
        pictures(args.out, Path(__file__).resolve().parents[1] / "img")
    print(tables(args.out))


if __name__ == "__main__":
    main()
