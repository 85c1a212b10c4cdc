"""The whole-body limits of ``data/body_limits.toml``: sourced, and what the humanoid enforces.

Each enforced limit is checked against the normal range of the source it names (in anatomical
terms), and the built skeleton's bounds against the file, both sides (the right one mirrored),
and the file's limits against an edited copy handed to :func:`build_model`.
"""

from __future__ import annotations

import math

import pytest

from solver.body.data import load_body_limits
from solver.body.models import build_model

LIMITS = load_body_limits()
#: Each enforced limit joint and the normal-range table it is built from.
NORMAL_OF = {
    "l_sternoclavicular": "sternoclavicular",
    "l_shoulder": "shoulder",
    "l_elbow": "elbow",
    "l_radiocarpal": "wrist",
    "l_hip": "hip",
    "l_knee": "knee",
    "l_talocrural": "ankle",
    "l_metatarsophalangeal_2": "first_metatarsophalangeal",
}


def test_every_table_names_a_known_source():
    sources = LIMITS["sources"]
    assert LIMITS["limits"]["source"] in sources
    for joint in NORMAL_OF:
        assert LIMITS["limits"][joint]["source"] in sources, joint
    for name, table in LIMITS["normal"].items():
        assert table and all(source in sources for source in table), name
    assert {"shoulder", "sternoclavicular", "elbow", "wrist", "hip", "knee", "ankle"} <= set(
        LIMITS["normal"]
    )
    assert "neck_head" in LIMITS["normal"]


def test_enforced_limits_are_the_named_sources_normal_ranges():
    """Anatomical ranges -> exp-map box: the hip flexes to -rx, the shoulder's abduction runs
    from -90 (arm at the side) to +90 (overhead), and so on (signs: body_limits.toml)."""
    lim = LIMITS["limits"]
    aaos = {k: v["aaos"] for k, v in LIMITS["normal"].items() if "aaos" in v}
    hip, knee, ankle = aaos["hip"], aaos["knee"], aaos["ankle"]
    assert lim["l_hip"]["rx"] == [-hip["flexion"], hip["extension"]]
    assert lim["l_hip"]["ry"] == [-hip["external_rotation"], hip["internal_rotation"]]
    assert lim["l_hip"]["rz"] == [-hip["abduction"], hip["adduction"]]
    assert lim["l_knee"]["angle"] == [-knee["extension"], knee["flexion"]]
    assert lim["l_talocrural"]["rx"] == [-ankle["dorsiflexion"], ankle["plantar_flexion"]]
    assert lim["l_talocrural"]["ry"] == [-ankle["inversion"], ankle["eversion"]]
    sh, wr, el = aaos["shoulder"], aaos["wrist"], aaos["elbow"]
    assert lim["l_shoulder"]["rx"] == [-90.0, sh["abduction"] - 90.0]
    assert lim["l_shoulder"]["ry"] == [-sh["external_rotation"], sh["internal_rotation"]]
    assert lim["l_shoulder"]["rz"] == [-sh["horizontal_adduction"], sh["horizontal_abduction"]]
    assert lim["l_elbow"]["angle"] == [el["extension"], el["flexion"]]
    assert lim["l_radiocarpal"]["rx"] == [-wr["flexion"], wr["extension"]]
    assert lim["l_radiocarpal"]["rz"] == [-wr["radial_deviation"], wr["ulnar_deviation"]]
    mtp = aaos["first_metatarsophalangeal"]
    assert lim["l_metatarsophalangeal_2"]["angle"] == [-mtp["extension"], mtp["flexion"]]


@pytest.mark.parametrize("spine", ["coupled8", "uncoupled24"])
def test_skeleton_enforces_the_file_on_both_sides(spine):
    sk = build_model(spine, body="full").skeleton
    for joint in NORMAL_OF:
        entry = LIMITS["limits"][joint]
        keys = ("angle",) if "angle" in entry else ("rx", "ry", "rz")
        left = sk.joint(joint)
        right = sk.joint("r" + joint[1:])
        for k, key in enumerate(keys):
            lo, hi = (math.radians(v) for v in entry[key])
            assert left.lower[k] == pytest.approx(lo) and left.upper[k] == pytest.approx(hi)
            if key in ("ry", "rz"):  # mirrored: negated and swapped
                assert right.lower[k] == pytest.approx(-hi) and right.upper[k] == pytest.approx(-lo)
            else:
                assert right.lower[k] == pytest.approx(lo) and right.upper[k] == pytest.approx(hi)


def test_an_edited_copy_changes_the_model_and_not_the_file():
    edited = load_body_limits()
    edited["limits"]["l_hip"]["rx"] = [-10.0, 10.0]  # Roaas & Andersson's hip extension, say
    sk = build_model("coupled8", body="full", limits=edited).skeleton
    assert sk.joint("l_hip").lower[0] == pytest.approx(math.radians(-10.0))
    assert sk.joint("r_hip").upper[0] == pytest.approx(math.radians(10.0))
    assert load_body_limits()["limits"]["l_hip"]["rx"] == [-120.0, 30.0]
    assert build_model("coupled8").skeleton.joint("l_hip").lower[0] == pytest.approx(
        math.radians(-120.0)
    )
