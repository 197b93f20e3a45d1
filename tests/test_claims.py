"""The claims table of benchmarks/compare_variants.py on hand-made curves."""

import numpy as np

from benchmarks.compare_variants import claims


def _curve(reach_at, steps=150):
    """Success 0 before ``reach_at``, 1 from it on (None: never)."""
    mean = np.zeros(steps)
    if reach_at is not None:
        mean[reach_at - 1:] = 1.0
    return {"mean": mean.tolist(), "std": [0.0] * steps}


def _variant(train, test, ood):
    return {"sets": {name: {"trajectory": _curve(at), "single": _curve(at)}
                     for name, at in (("training", train), ("test", test), ("OOD", ood))}}


def test_claims_reached_and_missed():
    result = {"settings": {"position": {
        "adapt_steps": 150,
        "curves": {"MP": _variant(40, 60, 120), "OP": _variant(None, None, None),
                   "MR": _variant(None, None, None)},
        "sac": {"env_steps": [[100 * (i + 1) for i in range(30)]],
                "success": [_curve(5, 30)["mean"]]},  # SAC reaches 90% at 500 env steps
    }}}
    rows = {r["claim"]: r for r in claims(result)}
    assert all(rows[c]["reached"] for c in rows if c.startswith("MP 100%"))
    assert rows["MP >= 80% on OOD tasks where OP fails"]["reached"]
    assert rows["MR below MP (test, single, 100 steps)"]["reached"]
    sac = rows["SAC from scratch needs >= 5x MP's steps (to 90%)"]
    assert sac["measured"]["ratio"] == 500 / 60 and sac["reached"]

    result["settings"]["position"]["curves"]["MP"] = _variant(40, 130, None)  # test too slow
    rows = {r["claim"]: r for r in claims(result)}
    assert not rows["MP 100% on test tasks within ~100 steps (single)"]["reached"]
    assert rows["MP 100% on training tasks within ~100 steps (single)"]["reached"]
    assert not rows["MP >= 80% on OOD tasks where OP fails"]["reached"]


def test_orientation_claim():
    result = {"settings": {"orientation": {
        "adapt_steps": 150,
        "curves": {"MP": _variant(50, 50, None), "OP": _variant(None, None, None)}}}}
    rows = claims(result)
    assert len(rows) == 2 and all(r["reached"] for r in rows)
