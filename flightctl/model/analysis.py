"""Spectrum and controllability of the discrete model, and its comparison with the paper."""

from __future__ import annotations

from typing import Any

import numpy as np

from flightctl.model.layout import INPUT_NAMES, STATE_NAMES
from flightctl.model.linear import LinearModel


def controllability_matrix(Ad: np.ndarray, Bd: np.ndarray) -> np.ndarray:
    """C = [B, A B, ..., A^{n-1} B]."""
    n = Ad.shape[0]
    blocks = [Bd]
    for _ in range(n - 1):
        blocks.append(Ad @ blocks[-1])
    return np.hstack(blocks)


def controllability_rank(Ad: np.ndarray, Bd: np.ndarray) -> int:
    """rank C, with a tolerance relative to the largest singular value (C is badly scaled)."""
    c = controllability_matrix(Ad, Bd)
    # Column scaling keeps the tiny position entries of Bd from looking like noise.
    c = c / np.maximum(np.linalg.norm(c, axis=0), 1e-300)
    s = np.linalg.svd(c, compute_uv=False)
    return int(np.sum(s > s[0] * 1e-10))


# Appendix B_d of the paper (rows x y z vx vy vz phi theta psi p q r, columns m1..m4), printed
# at u_lin = [0.5837, 0.5532, 0.5837, 0.5532].
PAPER_BD = np.array([
    [0, 0, 0, 0],
    [2.79e-6, 2.70e-6, 2.79e-6, -2.70e-6],
    [3.12e-4, 3.02e-4, 3.12e-4, 3.02e-4],
    [0, 0, 0, 0],
    [-1.11e-3, 1.08e-3, 1.11e-3, -1.08e-3],
    [0.062, 0.060, 0.062, 0.060],
    [0.034, 0.033, -0.034, -0.033],
    [0.034, -0.033, -0.034, 0.033],
    [-1.78e-3, 1.72e-3, -1.78e-3, 1.72e-3],
    [6.85, 6.64, -6.85, -6.64],
    [6.82, -6.60, -6.82, 6.60],
    [-0.356, 0.344, -0.356, 0.344],
])

# Rows where our corrected physics should agree with the paper's numbers (within the spread of
# the paper's asymmetric linearisation point, about 3 %), and why the others differ.
ROW_NOTES = {
    "z": "agrees (within the paper's 3 % spread of u_lin): Ts^2/2 f'(u)/m",
    "vz": "agrees: Ts f'(u)/m; this row is what implies m = 0.028 kg (erratum 7)",
    "psi": "agrees: Ts^2/2 q1 f'(u)/Izz, same sign pattern",
    "r": "agrees in magnitude and sign: Ts q1 f'(u)/Izz (erratum 4: torque law of the thrust)",
    "phi": "x0.5 and opposite sign: the paper's arm is ~0.066 m, twice d = L/sqrt(2) "
           "(erratum 7), and its roll sign is not FLU; ours is d(f3+f4-f1-f2)",
    "theta": "x0.5 (moment arm, erratum 7); ours is d(f2+f3-f1-f4) in FLU",
    "p": "x0.5 and opposite sign (moment arm and roll sign, as the phi row)",
    "q": "x0.5 (moment arm, erratum 7); sign pattern differs (FLU pitch)",
    "x": "paper prints zero; ours is the third-order ZOH term g Ts^3/6 B_q (~1e-6)",
    "y": "third-order ZOH term through roll; paper's entries have inconsistent signs",
    "vx": "paper prints zero; ours is the second-order term g Ts^2/2 B_q",
    "vy": "second-order ZOH term through roll; x0.5 with the moment arm",
}
AGREEING_ROWS = ("z", "vz", "psi", "r")


def paper_comparison(model: LinearModel) -> list[dict[str, Any]]:
    """Per state row: the paper's B_d entries beside ours, the ratio, and the explanation."""
    rows = []
    for i, name in enumerate(STATE_NAMES):
        ours = model.Bd[i]
        paper = PAPER_BD[i]
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(np.abs(paper) > 0, ours / np.where(paper == 0, 1, paper), np.nan)
        rows.append({
            "row": name,
            "paper": paper.tolist(),
            "ours": ours.tolist(),
            "ratio_ours_over_paper": [None if np.isnan(r) else float(r) for r in ratio],
            "agrees": name in AGREEING_ROWS,
            "note": ROW_NOTES[name],
        })
    return rows


def model_report(model: LinearModel) -> dict[str, Any]:
    """Everything `flightctl model --json` prints."""
    eig = np.linalg.eigvals(model.Ad)
    return {
        "ts_s": model.ts,
        "state_order": list(STATE_NAMES),
        "input_order": list(INPUT_NAMES),
        "trim_u": model.trim_u.tolist(),
        "Ad": model.Ad.tolist(),
        "Bd": model.Bd.tolist(),
        "eigenvalues": [[float(e.real), float(e.imag)] for e in eig],
        "spectral_radius": float(np.max(np.abs(eig))),
        "controllability_rank": controllability_rank(model.Ad, model.Bd),
        "paper_comparison": paper_comparison(model),
    }
