"""``lasst.scene.blind``: the participant meshes of one room, whatever method made them (the
scene's own topology with vertex colours, a remesh, a UV-textured atlas), have the same length,
the same GLB JSON byte for byte and, gzip-filled, the same transfer size; without the padding
they differ."""
from __future__ import annotations

import gzip

import numpy as np
import pytest

from lasst.scene.blind import (TEXTURE_SIZE, Layout, ParticipantMesh, gzip_size, gzip_to_size,
                               participant_glb, resample_texture)
from lasst.scene.export import parse_glb


def _three_methods():
    import xatlas

    from lasst.testing.synthetic import make_room

    room = make_room(seed=5, target_vertices=1500)
    v, f, c = room.vertices, room.faces, room.colors
    own = ParticipantMesh(v, f, colors=1 - c)                    # lasst: the scene's topology
    keep = np.arange(0, len(f), 2)
    used, inverse = np.unique(f[keep], return_inverse=True)
    fewer = ParticipantMesh(v[used], inverse.reshape(-1, 3), colors=c[used] * 0.5)
    vmap, af, uv = xatlas.parametrize(v.astype(np.float32), f.astype(np.uint32))
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (300, 500, 3), dtype=np.uint8)
    atlas = ParticipantMesh(v[vmap.astype(np.int64)], af.astype(np.int64), uv=uv,
                            texture=resample_texture(image))
    return [own, fewer, atlas]


def test_every_method_of_a_room_looks_the_same_but_for_its_colours():
    meshes = _three_methods()
    assert len({len(m.vertices) for m in meshes}) == 3 and {m.kind for m in meshes} == {
        "vertex", "texture"}
    layout = Layout.of(meshes)
    files = [participant_glb(m, layout) for m in meshes]
    assert len({len(b) for b in files}) == 1
    docs = [parse_glb(b)[0] for b in files]
    json_chunks = [b[20:20 + int.from_bytes(b[12:16], "little")] for b in files]
    assert len(set(json_chunks)) == 1, docs[0]
    assert docs[0]["images"] and "COLOR_0" in docs[0]["meshes"][0]["primitives"][0]["attributes"]
    sizes = [gzip_size(b) for b in files]
    target = max(sizes) + 64
    sent = [gzip_to_size(b, target) for b in files]
    assert {len(s) for s in sent} == {target}
    assert [gzip.decompress(s) for s in sent] == files
    # The look differs: the bytes after the JSON are not all alike.
    assert len({b[20 + len(json_chunks[0]):] for b in files}) == 3


def test_without_the_padding_the_methods_tell_apart():
    meshes = _three_methods()
    own_layout = [Layout.of([m]) for m in meshes]          # each padded to itself only
    files = [participant_glb(m, lay) for m, lay in zip(meshes, own_layout)]
    assert len({len(b) for b in files}) == 3
    docs = [parse_glb(b)[0] for b in files]
    counts = {d["accessors"][0]["count"] for d in docs}
    assert len(counts) == 3


def test_textures_are_resampled_to_the_one_size_and_bad_input_is_refused():
    big = np.zeros((2000, 3000, 4), dtype=np.uint8)
    assert resample_texture(big).shape == (TEXTURE_SIZE, TEXTURE_SIZE, 3)
    with pytest.raises(ValueError, match="uint8"):
        resample_texture(np.zeros((4, 4, 3), dtype=np.float32))
    v = np.eye(3)
    f = np.array([[0, 1, 2]])
    with pytest.raises(ValueError, match="exactly one"):
        ParticipantMesh(v, f)
    small = ParticipantMesh(v, f, colors=np.ones((3, 3)))
    with pytest.raises(ValueError, match="does not fit"):
        participant_glb(ParticipantMesh(np.vstack([v, v]), np.array([[0, 1, 2], [3, 4, 5]]),
                                        colors=np.ones((6, 3))), Layout.of([small]))
    with pytest.raises(ValueError, match="cannot be sent"):
        gzip_to_size(b"x" * 100, 10)


def test_a_participant_mesh_reads_back(tmp_path):
    meshes = _three_methods()
    for i, m in enumerate(meshes):
        m.save(tmp_path / f"{i}.npz")
        back = ParticipantMesh.load(tmp_path / f"{i}.npz")
        layout = Layout.of(meshes)
        assert participant_glb(back, layout) == participant_glb(m, layout)
