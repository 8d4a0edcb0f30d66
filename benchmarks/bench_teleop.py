"""Tele-operation: joint and force tracking like Najafi 2009 Figs. 4-7..4-11, step responses
like Figs. 2-12..2-15, and tracking error against round-trip delay (5 % loss).

    python benchmarks/bench_teleop.py [--out DIR]     (figures as PNG, default benchmarks/out)
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from stimnav.robots.models.najafi2009 import Najafi2009  # noqa: E402
from stimnav.robots.teleop.loop import TeleopConfig, run_simulated  # noqa: E402
from stimnav.robots.teleop.master import DOF_NAMES  # noqa: E402

DEG = 180 / math.pi


def plot_joints(run, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(5, 1, figsize=(9, 11), sharex=True)
    labels = ["pitch (deg)", "yaw (deg)", "roll (deg)", "palpation (mm)"]
    order = [1, 0, 2, 3]  # Fig. 4-7 pitch, 4-8 yaw, 4-9 rotation, 4-10 palpation
    for ax, i, lab in zip(axes, order, labels):
        k = DEG if i < 3 else 1.0
        ax.plot(run.t, run.master[:, i] * k, label="hand-controller (master)")
        ax.plot(run.t, run.wrist[:, i] * k, "--", label="wrist (slave)")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[4].plot(run.t, run.force_true_n, label="slave contact force")
    axes[4].plot(run.t, run.force_measured_n, ":", label="load cell, 1 Hz low-pass")
    axes[4].plot(run.t, run.force_display_n, "--", label="reflected to the hand")
    axes[4].set_ylabel("force (N)")
    axes[4].set_xlabel("time (s)")
    axes[4].legend(loc="upper right", fontsize=8)
    axes[4].grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def plot_delay(rows, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    d = [r[0] for r in rows]
    for i, name in enumerate(DOF_NAMES):
        ax.plot(d, [r[1][i] for r in rows], "o-", label=f"{name} ({'deg' if i < 3 else 'mm'})")
    ax.set_xlabel("round-trip delay (ms), 5 % loss, 10 ms jitter")
    ax.set_ylabel("RMS tracking error")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "out"))
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    try:
        import matplotlib  # noqa: F401

        have_mpl = True
    except ImportError:
        have_mpl = False
    wrist = Najafi2009()

    t = time.perf_counter()
    kid = run_simulated("kidney-scan", TeleopConfig(), wrist=wrist)
    wall = time.perf_counter() - t
    m = kid.metrics()
    print(f"kidney-scan, no delay: {kid.t[-1]:.1f} s simulated in {wall:.1f} s wall ({kid.t[-1] / wall:.1f}x real time)")
    for dof, e in m["tracking_error"].items():
        print(f"  {dof:<10} " + ", ".join(f"{k} {v:.3f}" for k, v in e.items()))
    print(f"  max contact force {m['max_force_n']:.2f} N, mean in contact {m['mean_contact_force_n']:.2f} N, "
          f"stable {m['stable']}")

    kid200 = run_simulated("kidney-scan", TeleopConfig(delay_ms=200, jitter_ms=10, loss=0.05), wrist=wrist)
    m2 = kid200.metrics()
    print("kidney-scan, 200 ms round trip, 10 ms jitter, 5 % loss:")
    for dof, e in m2["tracking_error"].items():
        print(f"  {dof:<10} " + ", ".join(f"{k} {v:.3f}" for k, v in e.items()))
    print(f"  max contact force {m2['max_force_n']:.2f} N, stable {m2['stable']}, holds {m2['hold_events']}")

    step = run_simulated("step", TeleopConfig(), wrist=wrist)
    ms = step.metrics()
    print("step (speed-limited by the supervisor), steady-state error: " + ", ".join(
        f"{d} {next(v for k, v in e.items() if k.startswith('steady')):.3f}" for d, e in ms["tracking_error"].items()))

    print("tracking error vs round-trip delay (sinusoid script, model-mediated reflection, 10 ms jitter, 5 % loss): "
          "RMS yaw/pitch/roll deg, palpation mm")
    print(f"{'delay ms':>8} {'yaw':>7} {'pitch':>7} {'roll':>7} {'palp':>7} {'maxF N':>7} {'stable':>7} {'excess mJ':>9}")
    rows = []
    for d in (0, 50, 100, 200):
        r = run_simulated("sinusoid", TeleopConfig(delay_ms=d, jitter_ms=10, loss=0.05, seed=d), wrist=wrist).metrics()
        rms = [next(iter(r["tracking_error"][n].values())) for n in DOF_NAMES]
        rows.append((d, rms))
        print(f"{d:>8} " + " ".join(f"{v:>7.3f}" for v in rms) +
              f" {r['max_force_n']:>7.2f} {str(r['stable']):>7} {r['stability']['max_channel_excess_mj']:>9.2f}")

    print("force reflection schemes (press script, 10 ms jitter, 5 % loss): felt/contact = transparency at the final hold")
    print(f"{'reflection':>10} {'PC':>5} {'n':>3} {'RTT ms':>6} {'stable':>7} {'slide p-p mm':>12} {'palp ss mm':>10} "
          f"{'felt/contact':>12} {'excess mJ':>9}")
    for mode, pc in (("direct", False), ("direct", True), ("model", False)):
        for n, d in ((1.0, 200), (3.0, 100), (3.0, 200), (6.0, 200), (3.0, 400)):
            run = run_simulated("press", TeleopConfig(delay_ms=d, jitter_ms=10, loss=0.05, force_scale=n, passivity=pc,
                                                      reflection=mode), wrist=wrist)
            r = run.metrics()
            st = r["stability"]
            hold = run.t > run.t[-1] - 0.5
            ratio = run.force_display_n[hold].mean() / max(n * run.force_true_n[hold].mean(), 1e-9)
            print(f"{mode:>10} {str(pc):>5} {n:>3g} {d:>6} {str(r['stable']):>7} {st['final_hold_peak_to_peak']['slide_mm']:>12.2f} "
                  f"{r['tracking_error']['palpation']['steady_state_mm']:>10.2f} {ratio:>12.2f} {st['max_channel_excess_mj']:>9.2f}")

    from stimnav.robots.teleop.udp import run_udp

    for d in (200,):
        t = time.perf_counter()
        run = run_udp("press", TeleopConfig(delay_ms=d, jitter_ms=10, loss=0.05))
        wall = time.perf_counter() - t
        r, link = run.metrics(), run.link
        print(f"UDP on 127.0.0.1, two processes, {d} ms round trip + 10 ms jitter + 5 % loss: {wall:.1f} s wall for "
              f"{run.t[-1]:.1f} s; datagrams master->slave {link['sent'][0]} sent, {link['received'][1]} received, "
              f"{link['stale'][1]} stale; one way measured {link['one_way_ms_mean'][0]:.1f} / "
              f"{link['one_way_ms_mean'][1]:.1f} ms mean, {link['one_way_ms_max'][0]:.1f} / {link['one_way_ms_max'][1]:.1f} "
              f"ms max; stable {r['stable']}, max force {r['max_force_n']:.2f} N")

    if have_mpl:
        plot_joints(kid, out / "teleop_kidney_scan.png", "kidney-scan, no delay (cf. Najafi 2009 Figs. 4-7..4-11)")
        plot_joints(kid200, out / "teleop_kidney_scan_200ms.png", "kidney-scan, 200 ms round trip, 5 % loss")
        plot_joints(step, out / "teleop_step.png", "steps through the supervisor (cf. Figs. 2-12..2-15)")
        plot_delay(rows, out / "teleop_delay.png")
        print(f"figures in {out}")
    else:
        print("matplotlib not installed: no figures")


if __name__ == "__main__":
    main()
