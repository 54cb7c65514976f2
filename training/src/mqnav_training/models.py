"""Network definitions: the paper's QuadNet and Mini-QuadNet (MQN) and our Compact model.

All take a normalised IMU window ``[B, 6, 120]`` (f_x f_y f_z w_x w_y w_z, body FRD).
"""

from __future__ import annotations

import torch
from torch import nn

WINDOW = 120


def _conv(cin: int, cout: int, k: int = 3) -> nn.Sequential:
    return nn.Sequential(nn.Conv1d(cin, cout, k, padding=k // 2), nn.ReLU())


class QuadNet(nn.Module):
    """QuadNet baseline (Shurin et al. 2022, as described by Hurwitz, Cohen, Klein): 7 Conv1d + 3 FC.

    Reconstruction (the paper gives only the shapes quoted below, not kernels or every width):

    ============  ===========================================  =====================
    layer         op (ReLU after each but the output)          shape out
    ============  ===========================================  =====================
    1  conv       6 -> 64, k=3, same padding                   120 x 64
    2  conv       64 -> 128, k=3                               120 x 128
    3  conv       128 -> 128, k=3   ("input 120x128x1")        120 x 128
    4  conv       128 -> 128, k=3   ("input 120x128x1")        120 x 128
    5  conv       128 -> 256, k=3   ("output 120x256x1")       120 x 256
    6  conv       256 -> 512, k=3                              120 x 512
    7  conv       512 -> 4096, k=120 (valid: a dense layer     1 x 4096
                  over the whole window, VGG "FC-as-conv")
    8  FC         4096 -> 4096 ("input and output 4096")       4096
    9  FC         4096 -> 512  ("output 512")                  512
    10 FC         dropout(p) then 512 -> n_out                 n_out
    ============  ===========================================  =====================

    Layer 7 holds 252 M of the 271 M parameters; the total (271.2 M with n_out=2) lands within 0.4 %
    of the paper's 272 M. ``n_out=2`` regresses (d, dh) with one shared trunk (the paper trains a
    second model for dh; a second output is the cheap equivalent). The Optuna-tuned dropout sits
    before the last FC layer.
    """

    def __init__(self, n_out: int = 2, dropout: float = 0.2):
        super().__init__()
        self.features = nn.Sequential(
            _conv(6, 64),
            _conv(64, 128),
            _conv(128, 128),
            _conv(128, 128),
            _conv(128, 256),
            _conv(256, 512),
            nn.Conv1d(512, 4096, WINDOW),
            nn.ReLU(),
        )
        self.head = nn.Sequential(
            nn.Flatten(),
            nn.Linear(4096, 4096),
            nn.ReLU(),
            nn.Linear(4096, 512),
            nn.ReLU(),
            nn.Dropout(dropout),
            nn.Linear(512, n_out),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x))


class MiniQuadNet(nn.Module):
    """Mini-QuadNet (MQN): QuadNet without conv layers 3, 4, 5 and FC layers 8, 9.

    ====  ===========================================  ==========
    1     conv 6 -> 64, k=3                            120 x 64
    2     conv 64 -> 128, k=3                          120 x 128
    6     conv 128 -> 64, k=3                          120 x 64
    7     conv 64 -> 4096, k=120 (dense over window)   1 x 4096
    10    dropout(p), FC 4096 -> n_out                 n_out
    ====  ===========================================  ==========

    With layers 3-5 gone, layer 6's input is layer 2's 128 channels; its width is set to 64 so that
    the model lands on the paper's 32 M parameters / 126 MB (31.5 M, 126.1 MB as float32): the paper
    states only those totals. Deleting the layers while keeping layer 6 at 512 would leave 252 M.
    """

    def __init__(self, n_out: int = 2, dropout: float = 0.2):
        super().__init__()
        self.features = nn.Sequential(
            _conv(6, 64),
            _conv(64, 128),
            _conv(128, 64),
            nn.Conv1d(64, 4096, WINDOW),
            nn.ReLU(),
        )
        self.head = nn.Sequential(nn.Flatten(), nn.Dropout(dropout), nn.Linear(4096, n_out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.features(x))


class _ResBlock(nn.Module):
    def __init__(self, cin: int, cout: int, k: int, stride: int = 1, dilation: int = 1):
        super().__init__()
        pad = dilation * (k - 1) // 2
        self.conv = nn.Conv1d(cin, cout, k, stride=stride, padding=pad, dilation=dilation, bias=False)
        self.bn = nn.BatchNorm1d(cout)
        self.act = nn.GELU()
        self.skip = None
        if stride != 1 or cin != cout:
            self.skip = nn.Sequential(nn.AvgPool1d(stride, stride) if stride > 1 else nn.Identity(),
                                      nn.Conv1d(cin, cout, 1, bias=False))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.bn(self.conv(x))
        s = x if self.skip is None else self.skip(x)
        return self.act(y + s)


class Compact(nn.Module):
    """Compact displacement network shipped with the daemon (< 50 k parameters).

    Input [B, 6, 120] normalised. Trunk: a small strided / dilated residual CNN
    (120 -> 60 -> 30 -> 15 samples, 24-64 channels, BatchNorm, GELU), then mean + max pooling
    over time and a two-layer head. Output [B, 6] =
    (dx_h, dy_h, dz_h, logvar_x, logvar_y, logvar_z): the displacement over the window in the
    heading frame at window start (x nose-horizontal, y right, z down; m) and the log-variance of
    each axis (ln m^2, clipped to [-12, 4]). Derived: d = ||(dx_h, dy_h)||, dh = -dz_h.
    """

    N_OUT = 6
    OUTPUT_NAMES = ["dx_h", "dy_h", "dz_h", "logvar_x", "logvar_y", "logvar_z"]
    MAX_PARAMS = 50_000
    LOGVAR_MIN, LOGVAR_MAX = -12.0, 4.0

    def __init__(self, dropout: float = 0.1):
        super().__init__()
        self.stem = nn.Sequential(nn.Conv1d(6, 24, 7, padding=3, bias=False), nn.BatchNorm1d(24), nn.GELU())
        self.blocks = nn.Sequential(
            _ResBlock(24, 32, 5, stride=2),  # 60
            _ResBlock(32, 32, 3, dilation=2),  # 60
            _ResBlock(32, 48, 5, stride=2),  # 30
            _ResBlock(48, 48, 3, dilation=2),  # 30
            _ResBlock(48, 64, 3, stride=2),  # 15
        )
        self.head = nn.Sequential(nn.Linear(2 * 64, 48), nn.GELU(), nn.Dropout(dropout), nn.Linear(48, self.N_OUT))
        n = count_parameters(self)
        assert n <= self.MAX_PARAMS, f"Compact has {n} parameters (> {self.MAX_PARAMS})"

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.blocks(self.stem(x))
        h = torch.cat([h.mean(dim=2), h.amax(dim=2)], dim=1)
        y = self.head(h)
        mu, logvar = y[:, :3], y[:, 3:]
        return torch.cat([mu, torch.clamp(logvar, self.LOGVAR_MIN, self.LOGVAR_MAX)], dim=1)


ARCHITECTURES = {"quadnet": QuadNet, "mqn": MiniQuadNet, "compact": Compact}
DISPLAY = {"quadnet": "QuadNet", "mqn": "MiniQuadNet", "compact": "Compact"}


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def count_parameters_meta(name: str, **kw) -> int:
    """Parameter count without allocating the weights (meta device)."""
    with torch.device("meta"):
        m = ARCHITECTURES[name](**kw)
    return count_parameters(m)


def build(name: str, **kw) -> nn.Module:
    return ARCHITECTURES[name](**kw)
