"""A category with too few views is left unstyled and named, through the real service: the
job succeeds, its status JSON lists the category under ``timings.skipped`` with its views and
bounds (from the run's report.json), and the job page says it (no browser needed)."""
from __future__ import annotations

from test_webapp_auth import sign_in


def test_a_skipped_category_is_named_in_the_job_status_and_page(webapp_service, small_room):
    _, mesh, labels = small_room
    r = webapp_service.upload_scene(mesh, labels)
    assert r.status_code == 201, r.text
    # six views wanted of six attempts: the floor finds them, the small cabinet does not
    r = webapp_service.post_job(r.json()["id"], {"floor": "a wooden floor",
                                                 "cabinet": "a white cabinet"},
                                iterations=2, options={"image_size": 64, "max_views": 6,
                                                       "min_views": 6, "search_candidates": 30,
                                                       "score_views": 3})
    assert r.status_code == 202, r.text
    job = webapp_service.wait_status(r.json()["id"], ("succeeded",), timeout=240)
    [skipped] = job["timings"]["skipped"]
    assert skipped["name"] == "cabinet" and skipped["min_views"] == 6
    assert skipped["views_found"] < 6
    lo, hi = skipped["ratio_bounds"]
    assert lo < 0.25 and hi > 0.7 and "need 6" in skipped["reason"]
    assert [c["name"] for c in job["timings"]["categories"]] == ["floor"]
    report = webapp_service.client.get(f"/jobs/{job['id']}/report.json").json()
    assert report["skipped"][0]["views_found"] == skipped["views_found"]
    c = sign_in(webapp_service.base_url)
    try:
        page = c.get(f"/app/jobs/{job['id']}").text
    finally:
        c.close()
    assert 'data-role="skipped"' in page
    assert (f"Not styled: <b>cabinet</b>, only {skipped['views_found']} views found (need 6; "
            f"bounds {lo:.2f}–{hi:.2f})") in page
