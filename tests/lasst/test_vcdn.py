import pytest
import torch

from lasst.vcdn import VCDN, fourier_features, progressive_band_weights, stylized_colors


def test_shapes_and_zero_start():
    net = VCDN(num_frequencies=16, width=32, depth=2, generator=torch.Generator().manual_seed(0))
    x = torch.rand(50, 3) * 2 - 1
    out = net(x)
    assert out.shape == (50, 3)
    assert torch.equal(out, torch.zeros(50, 3))      # zero-initialised last layer


def test_output_range_is_half_tanh():
    net = VCDN(num_frequencies=8, width=16, depth=1)
    with torch.no_grad():
        net.color_head[-1].weight.normal_(0, 50)
    out = net(torch.rand(100, 3))
    assert out.abs().max() <= 0.5 and out.abs().max() > 0.4


def test_fourier_features_reference_values():
    B = torch.tensor([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    p = torch.tensor([[0.25, 0.125, 0.0]])
    f = fourier_features(p, B)
    # [p, cos(2π·0.25), cos(2π·0.25), sin(...)...]
    expected = torch.tensor([[0.25, 0.125, 0.0, 0.0, 0.0, 1.0, 1.0]])
    torch.testing.assert_close(f, expected, atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        fourier_features(torch.rand(4, 2), B)


def test_frequencies_seeded_and_sorted_on_request():
    a = VCDN(num_frequencies=32, generator=torch.Generator().manual_seed(3))
    b = VCDN(num_frequencies=32, generator=torch.Generator().manual_seed(3))
    norms = a.B.norm(dim=1)
    assert not (norms[1:] >= norms[:-1]).all()          # released: the order drawn
    s = VCDN(num_frequencies=32, generator=torch.Generator().manual_seed(3),
             band_order="frequency")
    assert (s.B.norm(dim=1)[1:] >= s.B.norm(dim=1)[:-1]).all()
    assert torch.equal(a.B, b.B)
    assert torch.equal(a.trunk[0].weight, b.trunk[0].weight)


def test_progressive_encoding_opens_bands_in_order():
    w0 = progressive_band_weights(8, 0, 100, schedule="half_run")
    w_mid = progressive_band_weights(8, 25, 100, schedule="half_run")
    w_end = progressive_band_weights(8, 50, 100, schedule="half_run")
    assert w0.sum() == 0
    assert (w_mid[:-1] >= w_mid[1:]).all() and 0 < w_mid.sum() < 8
    assert torch.equal(w_end, torch.ones(8))
    with pytest.raises(ValueError, match="schedule must be one of released, half_run"):
        progressive_band_weights(8, 0, 100, schedule="linear")


def test_gradcheck_float64():
    net = VCDN(num_frequencies=4, width=8, depth=1).double()
    with torch.no_grad():
        net.color_head[-1].weight.normal_()
    x = torch.rand(5, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(net, (x,))


def test_stylized_colors_clamp():
    out = stylized_colors(torch.tensor([[0.9, 0.1, 0.5]]), torch.tensor([[0.3, -0.3, 0.0]]))
    torch.testing.assert_close(out, torch.tensor([[1.0, 0.0, 0.5]]))
