import torch

from mqnav_training import engine  # noqa: F401  (threads)
from mqnav_training.models import Compact, MiniQuadNet, QuadNet, count_parameters, count_parameters_meta


def test_compact_budget_and_shape():
    m = Compact().eval()
    assert count_parameters(m) <= 50_000
    out = m(torch.randn(3, 6, 120))
    assert out.shape == (3, 6)
    assert torch.all(out[:, 3:] >= Compact.LOGVAR_MIN) and torch.all(out[:, 3:] <= Compact.LOGVAR_MAX)


def test_mqn_count():
    n = count_parameters_meta("mqn")
    assert abs(n - 32e6) / 32e6 < 0.10, n
    assert abs(4 * n - 126e6) / 126e6 < 0.05  # ~126 MB as float32


def test_quadnet_count_meta():
    n = count_parameters_meta("quadnet")
    assert abs(n - 272e6) / 272e6 < 0.10, n


def test_paper_model_shapes_meta():
    with torch.device("meta"):
        for cls in (QuadNet, MiniQuadNet):
            assert cls()(torch.empty(2, 6, 120)).shape == (2, 2)
