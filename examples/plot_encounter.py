"""Render one crossing encounter: true, GNSS-degraded (observed) and worst-case positions with
the uncertainty boxes, as ``docs/encounter.png``.

The observer flies east, the intruder north, closing on the crossing point. The adversary
(``R = 0.5``, ``hide_danger``) displaces both aircraft ``R kappa_p = 30 m`` per axis away from
each other and makes the pair look diverging. Given the observation and the assumed bound
``R_max = 0.5``, each true position lies in a box of half-width ``R_max kappa_p = 30 m``
around its observed position; the worst-case state (lowest barrier ``h`` in those boxes)
is drawn for the paper's closed form and for the exact minimiser. Every number comes from
:mod:`uas_sep_env.filters`.

Usage::

    python examples/plot_encounter.py [--out docs/encounter.png]
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import torch

from uas_sep_env.bounds import GNSSBounds
from uas_sep_env.filters import adversarial_observation, observation_barrier, worst_case_state
from uas_sep_env.layout import ObservationLayout

R, R_MAX, KAPPA_P, KAPPA_V, ALPHA = 0.5, 0.5, 60.0, 2.0, 5.0
BOUNDS = GNSSBounds(kappa_pos_m=KAPPA_P, kappa_speed_mps=KAPPA_V)
LAYOUT = ObservationLayout(num_intruders=1)


def observation_row(own_speed: float, own_heading: float, rel: np.ndarray, speed: float,
                    heading: float) -> torch.Tensor:
    """A one-aircraft, one-slot observation ``(1, F)`` in float64."""
    row = torch.zeros(1, LAYOUT.size, dtype=torch.float64)
    row[0, LAYOUT.own_index("speed")] = own_speed
    row[0, LAYOUT.own_index("heading")] = own_heading
    row[0, LAYOUT.own_index("distance_to_goal")] = 3000.0
    for name, value in (("rel_east", rel[0]), ("rel_north", rel[1]), ("speed", speed),
                        ("heading", heading), ("valid", 1.0)):
        row[0, LAYOUT.intruder_column(0, name)] = value
    return row


def read(row: torch.Tensor) -> tuple[np.ndarray, float, float]:
    """(rel position intruder - own, own speed, intruder speed) of a row."""
    col = LAYOUT.intruder_column
    rel = np.array([row[0, col(0, "rel_east")].item(), row[0, col(0, "rel_north")].item()])
    return rel, row[0, LAYOUT.own_index("speed")].item(), row[0, col(0, "speed")].item()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).parents[1] / "docs" / "encounter.png")
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    own_heading, heading = 0.0, math.pi / 2
    p_own, p_int = np.array([0.0, 0.0]), np.array([10.0, -270.0])
    truth = observation_row(20.0, own_heading, p_int - p_own, 20.0, heading)
    observed = adversarial_observation(LAYOUT, truth, R, bounds=BOUNDS, alpha_s=ALPHA)
    rel_obs, v_own_obs, v_int_obs = read(observed)
    # The adversary moves both aircraft by the same amount in opposite directions.
    shift = 0.5 * ((rel_obs) - (p_int - p_own))
    q_own, q_int = p_own - shift, p_int + shift
    h_true = observation_barrier(LAYOUT, truth, ALPHA)[0, 0].item()
    h_obs = observation_barrier(LAYOUT, observed, ALPHA)[0, 0].item()

    fig, ax = plt.subplots(figsize=(10.0, 6.0), dpi=120)
    d_own = np.array([math.cos(own_heading), math.sin(own_heading)])
    d_int = np.array([math.cos(heading), math.sin(heading)])
    delta = R_MAX * KAPPA_P
    for centre in (q_own, q_int):
        ax.add_patch(Rectangle(centre - delta, 2 * delta, 2 * delta, fill=True, alpha=0.12,
                               color="tab:orange", lw=1.5))
        ax.add_patch(Rectangle(centre - delta, 2 * delta, 2 * delta, fill=False,
                               color="tab:orange", lw=1.5, ls="--"))

    def draw(own: np.ndarray, intruder: np.ndarray, v_own: float, v_int: float, style: dict,
             label: str) -> None:
        ax.plot(*np.stack([own, intruder]).T, ls=":", color=style["color"], lw=1)
        size = style.pop("s", 70)
        ax.scatter(*np.stack([own, intruder]).T, s=size, label=label, zorder=3, **style)
        style.pop("facecolors", None)
        style.pop("linewidths", None)
        for p, v, d in ((own, v_own, d_own), (intruder, v_int, d_int)):
            ax.annotate("", p + 3.0 * v * d, p, arrowprops={"arrowstyle": "->",
                                                            "color": style["color"], "lw": 1.5})

    draw(p_own, p_int, 20.0, 20.0, {"color": "tab:green", "marker": "o", "s": 220,
                                    "facecolors": "none", "linewidths": 2.0},
         f"true state s (h = {h_true:,.0f} m$^2$)")
    draw(q_own, q_int, v_own_obs, v_int_obs, {"color": "goldenrod", "marker": "s"},
         f"observed o, R = {R} (h = {h_obs:,.0f} m$^2$)")
    notes = {"paper": "; = s here", "exact": "; lower"}
    for solver, style in (("paper", {"color": "tab:red", "marker": "X"}),
                          ("exact", {"color": "tab:purple", "marker": "D"})):
        state = worst_case_state(LAYOUT, observed, R_MAX, bounds=BOUNDS, alpha_s=ALPHA, solver=solver)
        r_star = state.r[0, 0].numpy()             # p*_own - p*_intruder
        move = 0.5 * (r_star - (q_own - q_int))
        draw(q_own + move, q_int - move, state.own_speed[0].item(), state.speed[0, 0].item(),
             style, f"worst case s*, {solver} (h = {state.min_barrier[0].item():,.0f} m$^2${notes[solver]})")
    ax.add_patch(Rectangle((0, 0), 0, 0, color="tab:orange", alpha=0.3,
                           label=f"uncertainty boxes, R_max = {R_MAX} ($\\pm${delta:.0f} m)"))
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title("Crossing encounter under adversarial GNSS degradation\n"
                 f"arrows: 3 s of flight; kappa_p = {KAPPA_P:.0f} m, kappa_v = {KAPPA_V:.0f} m/s, "
                 f"alpha = {ALPHA:.0f} s", fontsize=10)
    ax.annotate("observer (flies east)", p_own, (p_own[0] + 45, p_own[1] + 45), fontsize=9,
                arrowprops={"arrowstyle": "-", "color": "grey"})
    ax.annotate("intruder (flies north)", p_int, (p_int[0] + 70, p_int[1] - 60), fontsize=9,
                arrowprops={"arrowstyle": "-", "color": "grey"})
    ax.grid(alpha=0.3)
    ax.legend(loc="center left", bbox_to_anchor=(1.02, 0.5), fontsize=9, framealpha=0.9)
    ax.set_xlim(-120, 220)
    ax.set_ylim(-380, 110)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(args.out, bbox_inches="tight")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
