"""Cross-validated fitting to a vehicle: shrinkage toward the base, refusal, variance recalibration.

Issue 12: fine-tuning the shipped model's head on four paths of a session made its fifth worse
(quadrotor 13.38: DRMSE 1.10 -> 1.47 m, with reference labels 1.56 m) and the fitted variance
~4x too small there (z RMS 1.99). A fit the vehicle's own unseen paths do not confirm must not
reach the filter, and the filter must not trust a network more than its error on unseen paths
justifies (a covariance smaller than the error is the worst defect: inflate, never deflate).

The procedure, all inside the fitting paths (a test path never enters it):

1. Leave-one-path-out cross-validation (every fitting path is the inner validation once; with a
   single path, its first and second halves in time). Each fold fits every candidate on the other
   paths and scores it on the held path with the fitting data's own labels (smoothed for a vehicle
   without a reference system):
   - ``base``: the base model unchanged;
   - ``affine``: a per-vehicle scale on the horizontal displacement and an offset per axis
     (``mu_xy' = s mu_xy + c_xy``, ``mu_z' = mu_z + c_z``: the network-error states of issue 12
     item 3 as constants; 4 parameters, least squares);
   - ``head-l2=<lam>``: the fully connected head fine-tuned on the trunk's features (the
     convolutions keep the base's features) with the beta-NLL plus ``lam`` times the squared
     distance to the base weights (shrinkage toward the base), its epoch count chosen by the folds
     (early stopping by the inner validation: the epoch with the lowest mean held-out DRMSE).
2. The candidate with the lowest mean held-out DRMSE wins only if it beats the base by at least
   ``margin`` (relative) on the mean *and* on a majority of the folds; otherwise the fit is refused
   and the base model kept (the figures are in the metadata either way).
3. The winner is refitted on all fitting paths (the chosen epoch count), and its variance is
   recalibrated on the folds' held-out predictions: per axis, ``k = mean(z^2)`` of the held-out
   residuals under the predicted variance, applied as ``logvar += ln max(k, 1)`` (inflate only).

Scale, offset and variance factor are folded into the last linear layer, so the exported graph is
the shipped Compact's (the daemon and ``mqnav eval`` run it unchanged).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from . import engine
from .engine import beta_nll
from .models import Compact

CANDIDATE_L2 = (1e-2, 1e-1)  # shrinkage strengths of the head candidates (per parameter, on the summed squares)
MAX_EPOCHS = 20
MAX_STEPS = 50  # optimiser steps per epoch at most (the quadrotor's ~1000 fitting windows: 16 of batch 64)
LR = 1e-3
RECIPE = ("cross-validated fit (cvfit.py): leave-one-path-out choice among the base, a scale + offset, the head "
          "with L2 to the base; refused unless it beats the base; variance inflated to the held-out z")
MARGIN = 0.03  # a fit must beat the base by 3 % of its held-out DRMSE (smoothed labels carry ~0.1 m error)


# ----------------------------------------------------------------------------------------------
# the network split into the trunk (fixed) and the head (fitted)
# ----------------------------------------------------------------------------------------------


def trunk_features(model: Compact, x: np.ndarray, batch: int = 512) -> torch.Tensor:
    """[N, 128] pooled trunk features (mean and max over time) of normalised windows."""
    model.eval()
    outs = []
    with torch.no_grad():
        for i in range(0, len(x), batch):
            h = model.blocks(model.stem(torch.as_tensor(x[i : i + batch])))
            outs.append(torch.cat([h.mean(dim=2), h.amax(dim=2)], dim=1))
    return torch.cat(outs) if outs else torch.zeros((0, 128))


def head_out(head: nn.Module, feats: torch.Tensor) -> np.ndarray:
    """The network's output from trunk features (the logvar clipped as Compact.forward does)."""
    head.eval()
    with torch.no_grad():
        y = head(feats)
    y = torch.cat([y[:, :3], torch.clamp(y[:, 3:], Compact.LOGVAR_MIN, Compact.LOGVAR_MAX)], dim=1)
    return y.double().numpy()


def drmse(out: np.ndarray, labels: np.ndarray) -> float:
    return float(np.sqrt(np.mean((labels[:, 0] - np.hypot(out[:, 0], out[:, 1])) ** 2)))


def fit_head(base_head: nn.Module, feats: torch.Tensor, y: torch.Tensor, lam: float, epochs: int, seed: int,
             on_epoch=None) -> nn.Module:
    """A copy of the head fitted by Adam on beta-NLL + lam * ||theta - theta_base||^2 (batch 64)."""
    import copy

    engine.set_seed(seed)
    head = copy.deepcopy(base_head)
    anchor = [q.detach().clone() for q in head.parameters()]
    for q in head.parameters():
        q.requires_grad_(True)
    opt = torch.optim.Adam(head.parameters(), lr=LR)
    g = torch.Generator().manual_seed(seed)
    # batch 64, larger on long logs (at most MAX_STEPS per epoch): the fitting cost stays flat in the
    # flight time (the car's 14 000 windows of a group would otherwise take ~15 min on these cores)
    batch = max(64, math.ceil(len(feats) / MAX_STEPS))
    for e in range(epochs):
        head.train()
        perm = torch.randperm(len(feats), generator=g)
        for b in range(math.ceil(len(feats) / batch)):
            idx = perm[b * batch : (b + 1) * batch]
            out = head(feats[idx])
            out = torch.cat([out[:, :3], torch.clamp(out[:, 3:], Compact.LOGVAR_MIN, Compact.LOGVAR_MAX)], dim=1)
            loss = beta_nll(out, y[idx]) + lam * sum(((q - a) ** 2).sum() for q, a in zip(head.parameters(), anchor))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        if on_epoch is not None:
            on_epoch(e + 1, head)
    head.eval()
    return head


def fit_affine(out: np.ndarray, y: np.ndarray) -> dict:
    """Least squares of ``y_xy = s mu_xy + c_xy`` (one scale, two offsets) and ``y_z = mu_z + c_z``."""
    n = len(out)
    a = np.zeros((2 * n, 3))
    a[:n, 0], a[n:, 0] = out[:, 0], out[:, 1]
    a[:n, 1], a[n:, 2] = 1.0, 1.0
    s, cx, cy = np.linalg.lstsq(a, np.concatenate([y[:, 0], y[:, 1]]), rcond=None)[0]
    return {"scale": float(s), "offset": [float(cx), float(cy), float(np.mean(y[:, 2] - out[:, 2]))]}


def apply_affine(out: np.ndarray, aff: dict) -> np.ndarray:
    o = out.copy()
    o[:, :2] = aff["scale"] * out[:, :2] + np.asarray(aff["offset"][:2])
    o[:, 2] = out[:, 2] + aff["offset"][2]
    return o


def fold_into_head(head: nn.Module, aff: dict | None, var_factor: list[float] | None) -> None:
    """Fold ``apply_affine`` and ``logvar += ln var_factor`` into the head's last linear layer (exact:
    the logvar clip comes after it)."""
    last = head[-1]
    with torch.no_grad():
        if aff is not None:
            last.weight[:2] *= aff["scale"]
            last.bias[:2] = aff["scale"] * last.bias[:2] + torch.tensor(aff["offset"][:2], dtype=last.bias.dtype)
            last.bias[2] += aff["offset"][2]
        if var_factor is not None:
            last.bias[3:] += torch.log(torch.tensor(var_factor, dtype=last.bias.dtype))


# ----------------------------------------------------------------------------------------------
# cross-validation and the choice
# ----------------------------------------------------------------------------------------------


def folds_of(paths: np.ndarray, starts: np.ndarray) -> list[tuple[str, np.ndarray]]:
    """(name, held-out mask): leave one path out; a single path is split in two halves in time."""
    names = sorted(set(paths.tolist()))
    if len(names) >= 2:
        return [(p, paths == p) for p in names]
    late = starts > np.median(starts)
    return [(f"{names[0]} first half", ~late), (f"{names[0]} second half", late)]


def candidates() -> list[str]:
    return ["base", "affine"] + [f"head-l2={lam:g}" for lam in CANDIDATE_L2]


def _lam(name: str) -> float:
    return float(name.split("=", 1)[1])


def cross_validate(model: Compact, feats: torch.Tensor, y: np.ndarray, labels: np.ndarray, paths: np.ndarray,
                   starts: np.ndarray, seed: int = 0) -> dict:
    """Held-out DRMSE of each candidate per fold, the head candidates per epoch, and the held-out outputs."""
    base_out = head_out(model.head, feats)
    yt = torch.as_tensor(y, dtype=torch.float32)
    folds = folds_of(paths, starts)
    res = {"folds": [f for f, _ in folds], "drmse": {c: [] for c in candidates()}, "by_epoch": {},
           "held_out": {c: np.zeros_like(base_out) for c in candidates()}}
    by_epoch_outs = {c: [] for c in candidates() if c.startswith("head")}
    for name, held in folds:
        tr = ~held
        res["drmse"]["base"].append(drmse(base_out[held], labels[held]))
        res["held_out"]["base"][held] = base_out[held]
        aff = fit_affine(base_out[tr], y[tr])
        o = apply_affine(base_out[held], aff)
        res["drmse"]["affine"].append(drmse(o, labels[held]))
        res["held_out"]["affine"][held] = o
        for c in by_epoch_outs:
            outs = []
            fit_head(model.head, feats[tr], yt[tr], _lam(c), MAX_EPOCHS, seed,
                     on_epoch=lambda _e, h: outs.append(head_out(h, feats[held])))
            by_epoch_outs[c].append((held, outs))
    for c, per_fold in by_epoch_outs.items():
        curve = [[drmse(outs[e], labels[held]) for held, outs in per_fold] for e in range(MAX_EPOCHS)]
        mean = [float(np.mean(v)) for v in curve]
        best = int(np.argmin(mean))
        res["by_epoch"][c] = {"mean_drmse": mean, "epochs": best + 1}
        res["drmse"][c] = curve[best]
        for held, outs in per_fold:
            res["held_out"][c][held] = outs[best]
    return res


def choose(cv: dict, margin: float = MARGIN) -> tuple[str, dict]:
    """The candidate with the lowest mean held-out DRMSE if it beats the base by ``margin`` on the
    mean and on a majority of the folds; else "base" (the fit refused)."""
    base = np.asarray(cv["drmse"]["base"])
    table = {c: {"mean_drmse": float(np.mean(v)), "folds_better": int(np.sum(np.asarray(v) < base)),
                 "fold_drmse": [float(x) for x in v]} for c, v in cv["drmse"].items()}
    best = min((c for c in table if c != "base"), key=lambda c: table[c]["mean_drmse"])
    ok = (table[best]["mean_drmse"] <= (1.0 - margin) * table["base"]["mean_drmse"]
          and table[best]["folds_better"] * 2 > len(base))
    return (best if ok else "base"), table


def variance_factor(out: np.ndarray, y: np.ndarray) -> dict:
    """Per axis mean(z^2) of held-out residuals under the predicted variance, and the factor applied
    (inflate only: a network never becomes more confident than its base claimed)."""
    z2 = (y - out[:, :3]) ** 2 / np.exp(out[:, 3:])
    k = np.mean(z2, axis=0)
    return {"z_rms_held_out": [float(v) for v in np.sqrt(k)], "factor": [float(max(v, 1.0)) for v in k]}


def calibration(record: dict) -> dict:
    """The model metadata's ``output.variance_calibrated`` for a ``fit_vehicle`` record: the factors
    folded into the log-variance (the filter then leaves out its platform's own inflation)."""
    return {"factors": list(record["variance"]["factor"]),
            "method": "leave-one-path-out held-out mean z^2 per axis, inflate only (cvfit.py)"}


def fit_vehicle(model: Compact, x: np.ndarray, y: np.ndarray, labels: np.ndarray, paths: np.ndarray,
                starts: np.ndarray, seed: int = 0, margin: float = MARGIN) -> tuple[Compact, dict]:
    """The procedure of the module doc on normalised windows ``x`` with targets ``y`` (dx_h, dy_h,
    dz_h) and labels (for DRMSE). Modifies ``model``'s head in place; returns it and the record."""
    feats = trunk_features(model, x)
    cv = cross_validate(model, feats, y, labels, paths, starts, seed)
    chosen, table = choose(cv, margin)
    aff, epochs = None, None
    if chosen == "affine":
        aff = fit_affine(head_out(model.head, feats), y)
    elif chosen.startswith("head"):
        epochs = cv["by_epoch"][chosen]["epochs"]
        fitted = fit_head(model.head, feats, torch.as_tensor(y, dtype=torch.float32), _lam(chosen), epochs, seed)
        model.head.load_state_dict(fitted.state_dict())
    var = variance_factor(cv["held_out"][chosen], y)
    fold_into_head(model.head, aff, var["factor"])
    record = {"method": "leave-one-path-out choice among base / affine / head with L2 to the base; "
                        "variance inflated to the held-out z (cvfit.py)",
              "folds": cv["folds"], "candidates": table, "head_epochs_by_cv": {c: v["epochs"] for c, v in
                                                                               cv["by_epoch"].items()},
              "chosen": chosen, "refused": chosen == "base", "margin": margin, "epochs": epochs,
              "affine": aff, "variance": var, "windows": int(len(x))}
    return model, record
