"""What a trial's browser fetches, light: the room's geometry once per participant and scene,
then per trial only the two candidates' colours; and the practice trial's pair.

Every lasst result of a scene has the scene's geometry, so the room travels once (a GLB with the
original's colours, the same file for every condition, cacheable) under a name derived from the
participant and the scene; each trial's Room A and Room B are colour payloads
(:mod:`lasst.scene.color_payload`, 3 bytes per vertex: one length per scene whatever the
condition) under the trial's own fresh names. A name answers to its participant's cookie only.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.core.errors import Invalid, NotFound
from server.core.models import Job, Scene
from server.core.scene_files import load_scene_for_job
from server.core.schemas import SceneStored
from server.core.storage import Storage
from server.core.viewer_mesh import result_colors
from study_app.models import Asset, Pair, Participant, Study, Trial

# Mean absolute colour change (8-bit sRGB, over vertices and channels) from which an edited room
# is plainly different from its original; a practice result below it is strengthened to it.
VISIBLE_CHANGE = 24.0
PRACTICE_CANDIDATES = 3  # pairs looked at (their colours are cached for the trials)


def room_name(participant: Participant, original_asset: str) -> str:
    """The participant's name for one scene's room: the same for all their trials of it."""
    return hashlib.sha256(f"room|{participant.id}|{participant.code}|{original_asset}"
                          .encode()).hexdigest()[:32]


def room_asset(session: Session, participant: Participant, name: str,
               practice_pair: Pair | None) -> str | None:
    """The original (scene) asset behind one of the participant's room names (None: not one)."""
    originals = set(session.scalars(
        select(Pair.asset_original).join(Trial, Trial.pair_id == Pair.id)
        .where(Trial.participant_id == participant.id)).all())
    if practice_pair is not None:
        originals.add(practice_pair.asset_original)
    return next((a for a in originals if room_name(participant, a) == name), None)


def colors_key(token: str) -> str:
    return f"study_cache/{token}.rgb"


def _scene_of(session: Session, asset: Asset) -> tuple[Scene, Job | None]:
    job = session.get(Job, asset.job_id) if asset.job_id is not None else None
    scene = session.get(Scene, job.scene_id if job is not None else asset.scene_id)
    if scene is None:
        raise NotFound("no such asset")
    return scene, job


def asset_colors(session: Session, study: Study, token: str, storage: Storage) -> np.ndarray:
    """The sRGB vertex colours of one asset: a result's, or the scene's own for the original."""
    asset = session.get(Asset, token)
    if asset is None or asset.study_id != study.id:
        raise NotFound("no such asset")
    scene, job = _scene_of(session, asset)
    try:
        if job is not None:
            obj = storage.result_key(job.result_dir)
            if obj is None or not storage.exists(obj):
                raise NotFound("the result behind this asset is no longer in storage")
            colors = result_colors(storage, obj)
            if len(colors) != scene.num_vertices:
                raise Invalid(f"the result has {len(colors)} vertex colours but its scene has "
                              f"{scene.num_vertices} vertices")
            return colors
        return np.asarray(load_scene_for_job(storage, SceneStored.model_validate(scene),
                                             "gt").colors)
    except Invalid as exc:
        raise Invalid(f"this room cannot be shown in the viewer: {exc}") from None


def colors_bytes(session: Session, study: Study, token: str, storage: Storage) -> bytes:
    """The colour payload of one asset, built on first use and cached in the storage."""
    from lasst.scene.color_payload import color_payload

    key = colors_key(token)
    if not storage.exists(key):
        storage.write(key, color_payload(asset_colors(session, study, token, storage)))
    with storage.open(key) as fh:
        return fh.read()


# --- the practice trial ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Practice:
    """The practice trial of the instructions page: an edited room against the unedited one (as
    a catch trial, so the answer is plain), never stored as a trial or a choice. The edited room
    is the study's result that changes its room most, strengthened where even that change is
    hard to see, so the feedback never names a difference nobody can see. Its names and its
    sides derive from the participant's random code: the same practice on a reload, names that
    repeat nowhere else."""

    pair: Pair
    edited_on_left: bool
    names: dict[str, str]
    # The payload of the edited side (``edited_key`` in the storage) differs plainly.
    visible: bool


def practice_key(study: Study) -> str:
    return f"study_cache/practice-{study.id}.rgb"


def _practice_choice(session: Session, study: Study, storage: Storage) -> tuple[int, bool] | None:
    """(pair id, visible) of the study's practice, chosen once and remembered in the storage."""
    from lasst.scene.color_payload import color_payload

    meta_key = f"study_cache/practice-{study.id}.json"
    if storage.exists(meta_key) and storage.exists(practice_key(study)):
        with storage.open(meta_key) as fh:
            meta = json.load(fh)
        if session.get(Pair, meta["pair"]) is not None:
            return meta["pair"], meta["visible"]
    pairs = list(session.scalars(select(Pair).where(Pair.study_id == study.id)
                                 .order_by(Pair.id)).all())
    if not pairs:
        return None
    from lasst.scene.color_payload import read_color_payload

    def colours(token: str) -> np.ndarray:  # through the trials' cache, which this fills
        data = colors_bytes(session, study, token, storage)
        return read_color_payload(data, len(data) // 3)

    # A result made elsewhere has its own geometry, no colours on the room's: not a practice.
    made_elsewhere = set(session.scalars(select(Asset.token).where(
        Asset.study_id == study.id, Asset.result_id.is_not(None))).all())
    best = None
    for pair in [p for p in pairs if {p.asset_a, p.asset_b} - made_elsewhere][:PRACTICE_CANDIDATES]:
        original = colours(pair.asset_original)
        for token in {pair.asset_a, pair.asset_b} - made_elsewhere:
            edited = colours(token)
            change = float(np.abs(edited - original).mean() * 255.0)
            if best is None or change > best[0]:
                best = (change, pair, original, edited)
    if best is None:
        return None
    change, pair, original, edited = best
    if 0 < change < VISIBLE_CHANGE:  # strengthen the same edit until it is plain
        edited = np.clip(original + (edited - original) * (VISIBLE_CHANGE / change), 0.0, 1.0)
        change = float(np.abs(edited - original).mean() * 255.0)
    visible = change >= VISIBLE_CHANGE * 0.75
    storage.write(practice_key(study), color_payload(edited))
    storage.write(meta_key, json.dumps({"pair": pair.id, "visible": visible}).encode())
    return pair.id, visible


def practice_for(session: Session, study: Study, participant: Participant,
                 storage: Storage) -> Practice | None:
    """The participant's practice trial (None: the study has no pair yet)."""
    chosen = _practice_choice(session, study, storage)
    if chosen is None:
        return None
    seed = hashlib.sha256(f"practice|{participant.id}|{participant.code}".encode()).digest()
    names = {role: hashlib.sha256(seed + role.encode()).hexdigest()[:32]
             for role in ("original", "left", "right")}
    return Practice(session.get(Pair, chosen[0]), bool(seed[8] & 1), names, chosen[1])


def practice_colors(session: Session, study: Study, participant: Participant, name: str,
                    storage: Storage) -> bytes | None:
    """The colour payload behind one of the participant's practice names (None: not one)."""
    practice = practice_for(session, study, participant, storage)
    if practice is None or name not in (practice.names["left"], practice.names["right"]):
        return None
    edited_side = "left" if practice.edited_on_left else "right"
    if name == practice.names[edited_side]:
        with storage.open(practice_key(study)) as fh:
            return fh.read()
    return colors_bytes(session, study, practice.pair.asset_original, storage)


def finish_practice(session: Session, study: Study, participant: Participant, side: str,
                    storage: Storage) -> Practice | None:
    """The practice answered: remembered as done (the answer itself is not kept). Returns the
    practice (None: the study has no pair, nothing to practise)."""
    from server.core.db import utcnow

    if side not in ("left", "right"):
        raise Invalid(f"side must be 'left' or 'right', got {side!r}")
    practice = practice_for(session, study, participant, storage)
    if practice is None:
        return None
    if participant.practice_done_at is None:
        participant.practice_done_at = utcnow()
        session.commit()
    return practice
