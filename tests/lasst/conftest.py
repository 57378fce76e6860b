import pytest

from lasst.testing.synthetic import make_room
from lasst.testing import save_tiny_clip


@pytest.fixture(scope="session")
def tiny_clip_dir(tmp_path_factory):
    """A tiny CLIP saved with save_pretrained, loaded like any user's model."""
    return save_tiny_clip(tmp_path_factory.mktemp("tiny_clip"))


@pytest.fixture(scope="session")
def tiny_clip(tiny_clip_dir):
    from lasst.clip import load_clip

    return load_clip(str(tiny_clip_dir), device="cpu", precision="float32")


@pytest.fixture(scope="session")
def small_room():
    return make_room(seed=0)
