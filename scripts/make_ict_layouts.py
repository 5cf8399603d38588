#!/usr/bin/env python
"""Write the two ICT-FaceKit marker layouts shipped in docs/examples (developer tool).

    python scripts/make_ict_layouts.py ../shared/data/ict

* ``ict_landmarks68.json``: the 68 Multi-PIE landmark vertices, named by group.
* ``ict_studio60.json``: a 60-marker layout like a studio would glue on: forehead, brows, nose,
  cheeks, the outer lip contour (no inner-lip markers), chin and jaw. Positions are offsets from
  the landmarks, snapped to the front-most face vertex under each point.
Both are marker name -> vertex index, with the regions (model divisions) for ``method="regions"``.
"""

import json
import pathlib
import sys

import numpy as np

LM_NAMES = (
    [f"Jaw{i:02d}" for i in range(17)]
    + [f"BrowR{i}" for i in range(5)] + [f"BrowL{i}" for i in range(5)]
    + [f"NoseBridge{i}" for i in range(4)] + [f"NoseBase{i}" for i in range(5)]
    + [f"EyeR{i}" for i in range(6)] + [f"EyeL{i}" for i in range(6)]
    + ["MouthCornerR", "UpperLipR2", "UpperLipR1", "UpperLipM", "UpperLipL1", "UpperLipL2",
       "MouthCornerL", "LowerLipL2", "LowerLipL1", "LowerLipM", "LowerLipR1", "LowerLipR2"]
    + ["InnerCornerR", "InnerUpperR", "InnerUpperM", "InnerUpperL", "InnerCornerL",
       "InnerLowerL", "InnerLowerM", "InnerLowerR"]
)
assert len(LM_NAMES) == 68


def main(folder):
    folder = pathlib.Path(folder)
    d = np.load(folder / "ict_face.npz")
    nv = int(d["face_region_nverts"])
    X = d["neutral"][:nv].astype(np.float64)
    idx = json.loads((folder / "landmarks_multipie68.json").read_text())["indices"]
    lm = dict(zip(LM_NAMES, idx, strict=True))
    P = {n: X[i] for n, i in lm.items()}

    def front(x, y, r=0.35):
        near = np.nonzero((X[:, 0] - x) ** 2 + (X[:, 1] - y) ** 2 < r * r)[0]
        if near.size == 0:
            raise SystemExit(f"no vertex near ({x}, {y})")
        return int(near[np.argmax(X[near, 2])])

    lower_lm = ["LowerLipL2", "LowerLipL1", "LowerLipM", "LowerLipR1", "LowerLipR2",
                "InnerLowerL", "InnerLowerM", "InnerLowerR"]
    regions68 = {
        "lower_lip": {"markers": lower_lm + ["MouthCornerL", "MouthCornerR", "Jaw07", "Jaw08",
                                             "Jaw09"], "around": lower_lm},
        "left_eye": {"markers": "all", "around": [f"EyeL{i}" for i in range(6)]},
        "right_eye": {"markers": "all", "around": [f"EyeR{i}" for i in range(6)]},
        "upper_face": {"markers": "all"},
    }
    out68 = {"format": "jaxface-layout", "version": 1, "units": "cm",
             "mesh": "ICT-FaceKit face region (first 9,409 vertices)",
             "markers": lm, "regions": regions68}
    studio: dict[str, int] = {}
    for s, sign in (("L", 1), ("R", -1)):
        b = "BrowL" if s == "L" else "BrowR"
        order = range(5) if s == "L" else range(4, -1, -1)  # inner -> outer
        bi = [P[f"{b}{i}"] for i in order]
        for k, name in zip([0, 2, 4], ["BrowIn", "BrowMid", "BrowOut"], strict=True):
            studio[f"{name}_{s}"] = front(bi[k][0], bi[k][1] + 0.3)
        studio[f"BrowUp_{s}"] = front(bi[2][0], bi[2][1] + 1.2)
        studio[f"ForeHead_{s}"] = front(sign * 2.6, P["BrowL2"][1] + 2.6)
        studio[f"Temple_{s}"] = front(sign * 6.0, 3.0)
        studio[f"UnderEye_{s}"] = front(sign * 3.2, 1.9)
        studio[f"UnderEyeOut_{s}"] = front(sign * 4.6, 2.0)
        studio[f"CheekBone_{s}"] = front(sign * 5.2, 0.6)
        studio[f"CheekUp_{s}"] = front(sign * 3.6, 0.2)
        studio[f"CheekMid_{s}"] = front(sign * 4.4, -1.6)
        studio[f"CheekLow_{s}"] = front(sign * 4.6, -3.6)
        studio[f"Nasolabial_{s}"] = front(sign * 2.6, -1.6)
        studio[f"Nostril_{s}"] = front(sign * 1.3, -0.6)
        studio[f"CheekOut_{s}"] = front(sign * 6.0, -1.0)
        studio[f"Jaw1_{s}"] = front(sign * 6.2, -2.6)
        studio[f"Jaw2_{s}"] = front(sign * 5.2, -5.2)
        studio[f"Jaw3_{s}"] = front(sign * 3.4, -6.6)
        studio[f"Mentalis_{s}"] = front(sign * 1.2, -5.4)
    studio["ForeHead_M"] = front(0.0, P["BrowL0"][1] + 2.8)
    studio["ForeHeadHigh_M"] = front(0.0, P["BrowL0"][1] + 4.4)
    studio["BrowCenter"] = front(0.0, P["BrowL0"][1] - 0.1)
    studio["NoseBridge"] = lm["NoseBridge1"]
    studio["NoseTip"] = lm["NoseBridge3"]
    studio["Philtrum"] = front(0.0, (P["UpperLipM"][1] + P["NoseBase2"][1]) / 2)
    for n in ["MouthCornerR", "UpperLipR2", "UpperLipR1", "UpperLipM", "UpperLipL1",
              "UpperLipL2", "MouthCornerL", "LowerLipL2", "LowerLipL1", "LowerLipM",
              "LowerLipR1", "LowerLipR2"]:
        studio[n] = lm[n]
    studio["Chin_M"] = lm["Jaw08"]
    studio["ChinUp_M"] = front(0.0, (P["LowerLipM"][1] + P["Jaw08"][1]) / 2)
    studio["Chin_L"] = front(1.6, P["Jaw08"][1] + 0.5)
    studio["Chin_R"] = front(-1.6, P["Jaw08"][1] + 0.5)
    assert len(set(studio.values())) == len(studio), "two markers snapped to one vertex"
    lower60 = ["LowerLipL2", "LowerLipL1", "LowerLipM", "LowerLipR1", "LowerLipR2"]
    regions60 = {
        "lower_lip": {"markers": lower60 + ["MouthCornerL", "MouthCornerR", "ChinUp_M",
                                            "Mentalis_L", "Mentalis_R", "Chin_M"],
                      "around": lower60},
        "left_eye": {"markers": "all", "around": ["BrowMid_L", "BrowOut_L", "UnderEye_L",
                                                   "UnderEyeOut_L"]},
        "right_eye": {"markers": "all", "around": ["BrowMid_R", "BrowOut_R", "UnderEye_R",
                                                    "UnderEyeOut_R"]},
        "upper_face": {"markers": "all"},
    }
    print(len(studio), "studio markers")
    out60 = {"format": "jaxface-layout", "version": 1, "units": "cm",
             "mesh": "ICT-FaceKit face region (first 9,409 vertices)",
             "markers": studio, "regions": regions60}
    here = pathlib.Path(__file__).resolve().parents[1] / "docs" / "examples"
    (here / "ict_landmarks68.json").write_text(json.dumps(out68, indent=1))
    (here / "ict_studio60.json").write_text(json.dumps(out60, indent=1))
    print("wrote", here / "ict_landmarks68.json", here / "ict_studio60.json")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "../shared/data/ict")
