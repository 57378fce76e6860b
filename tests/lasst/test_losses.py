import colorsys
import math

import numpy as np
import pytest
import torch

from lasst.losses import forbidden_loss, hsv_loss, rgb_loss, rgb_to_hsv, semantic_loss


def test_rgb_to_hsv_matches_colorsys():
    rgb = torch.rand(200, 3, dtype=torch.float64)
    ours = rgb_to_hsv(rgb).numpy()
    ref = np.array([colorsys.rgb_to_hsv(*c) for c in rgb.tolist()])
    np.testing.assert_allclose(ours, ref, atol=1e-6)
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        rgb_to_hsv(torch.rand(3))


def test_hue_distance_is_circular():
    a = torch.tensor([[1.0, 0.0, 0.02]])   # hue just below 1
    b = torch.tensor([[1.0, 0.02, 0.0]])   # hue just above 0
    loss = hsv_loss(a, b, (1.0, 0.0, 0.0))
    assert loss.item() < 0.01


def test_hsv_loss_reference_value():
    a = torch.tensor([[1.0, 0.0, 0.0]])          # h 0, s 1, v 1
    b = torch.tensor([[0.0, 0.5, 0.5]])          # h 0.5, s 1, v 0.5
    loss = hsv_loss(a, b, (0.2, 0.3, 0.3), shifted=False)
    assert abs(loss.item() - (0.2 * 0.5 + 0.3 * 0.0 + 0.3 * 0.5)) < 1e-6
    # released input 0.5c + 0.5: (1, .5, .5) h 0 s .5 v 1; (.5, .75, .75) h .5 s 1/3 v .75
    shifted = hsv_loss(a, b, (0.2, 0.3, 0.3))
    assert abs(shifted.item() - (0.2 * 0.5 + 0.3 * (0.5 - 1 / 3) + 0.3 * 0.25)) < 1e-6
    assert hsv_loss(b, b, (1, 1, 1)).item() == 0


def test_hsv_loss_gradcheck():
    a = (torch.rand(6, 3, dtype=torch.float64) * 0.8 + 0.1).requires_grad_()
    b = torch.rand(6, 3, dtype=torch.float64) * 0.8 + 0.1
    assert torch.autograd.gradcheck(lambda x: hsv_loss(x, b, (0.2, 0.3, 0.3)), (a,))


def test_rgb_loss_and_shape_check():
    a, b = torch.zeros(2, 3), torch.ones(2, 3)
    assert rgb_loss(a, b, 0.2).item() == pytest.approx(0.2)
    with pytest.raises(ValueError, match="shapes differ"):
        rgb_loss(a, torch.ones(3, 3), 1.0)


def test_semantic_and_forbidden_losses():
    """Cosines of means, not means of cosines: the embeddings differ in norm and direction so
    each reading gives another number."""
    target = torch.tensor([1.0, 0.0])
    emb = torch.tensor([[2.0, 0.0], [0.0, 1.0]])        # mean (1, 0.5)
    # cos((1, .5), (1, 0)) = 0.8944; mean of cosines 0.5; cos of the unit mean 0.7071
    assert semantic_loss(emb, target).item() == pytest.approx(-2 / math.sqrt(5), abs=1e-6)
    forb = torch.tensor([[1.0, 0.0], [1.0, 1.0]])        # mean (1, 0.5)
    # cos(mean image, mean forbidden) = 1; a mean of cosines would give (0.894 + 0.949) / 2
    assert forbidden_loss(emb, forb, 0.1).item() == pytest.approx(0.0, abs=1e-6)
    forb2 = torch.tensor([[0.0, 1.0], [0.0, 3.0]])       # mean (0, 2)
    # cos((1, .5), (0, 2)) = 0.4472 -> 0.1 (0.4472 - 1)
    assert forbidden_loss(emb, forb2, 0.1).item() == pytest.approx(0.1 * (1 / math.sqrt(5) - 1),
                                                                   abs=1e-6)
