"""``uvd eval``: the paper's Table II on simulated hospital scenes with exact ground truth.

Protocol (the paper's, seeded): for each of the five targets of :mod:`drivers.sim_scenes`,
20 camera poses in the arm's workspace, four frames per pose with 0, 1, 2 and 3 of the
paper's objects for that target placed at random: 400 frames, 600 object appearances.
``--quick``: one pose per target (20 frames, 30 appearances), for the tests.

Each frame is rendered by the simulated camera (D435-like optics and noise, 640 x 480),
encoded once by the segmenter, then run through each detection backend:

* ``geometric``: uvd's embedded detector (depth and colour, the prompt's words ignored);
* ``gt-boxes``: boxes taken from ground truth (one per connected visible piece of a target
  surface for the target pass; one per visible object for the fine and the non-target
  passes), to isolate the segmenter and the mask algebra from detection.

Scores, from the per-pixel instance image of the render, with the paper's definitions:

* **T** = 1 when at least half of the visible target surface is in the target mask; the
  geriatric chair's seat and armrests are two surfaces, 0.5 each (a surface out of view is
  left out and the visible one weighs 1). Visible means seen by the camera, so what an
  object hides is not counted: the unobstructed surface.
* **NT** = 1 per object appearance when no visible part of it is in the target mask. The
  pixel tolerance: the object's pixels within ``RIM_PX`` (2) of its silhouette are not
  judged (a mask edge a pixel off is no visible mis-segmentation), and at most
  ``NT_TOLERANCE_PX`` (5) of the others may be in the mask; a thin object whose core would
  keep fewer than ``MIN_VISIBLE_PX`` pixels (eyeglasses' frames, tubing) is judged on all its
  pixels. An object with fewer than ``MIN_VISIBLE_PX`` visible pixels (out of view, hidden)
  is no appearance.
* **NT strict** (``NT_with_ntm_strict``, ``NT_without_ntm_strict``): the paper's rule as
  written: 1 only when not one visible pixel of the object is in the target mask (no rim
  left out, no pixel allowance); the same appearances.
* **with / without the non-target mask**: the target mask after removing the non-target mask
  (what uvd cleans), and the eroded target mask alone (the paper's "without NTM"). T is
  scored on the mask with it; ``T_without_ntm`` is in the JSON too.

``--precisions fp32,int8`` runs every frame through the segmenter at both precisions (each
encodes the frame once; the detectors' boxes are the same) and scores each, as backends
``geometric (fp32)``, ``geometric (int8)``, ...; the JSON's ``agreement`` gives, per backend
and target, the IoU of every mask the second precision decoded with the first's mask for the
same box (``perception.segmenter.precision`` keeps int8 the default only when each is
>= 0.97 and T and NT move by at most one point: docs/perception.md).
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, cast

import cv2
import numpy as np
from numpy.typing import NDArray

from uvd.errors import PerceptionError
from uvd.frame import RgbdFrame

POSES_PER_TARGET = 20
OBJECT_COUNTS = (0, 1, 2, 3)
#: object pixels that may lie in the target mask before an object counts as lit
NT_TOLERANCE_PX = 5
#: an object's pixels this close to its silhouette (px) are not judged, unless it is thin
RIM_PX = 2
#: visible pixels an object needs to count as an appearance
MIN_VISIBLE_PX = 20
#: visible pixels a target surface needs to be scored in a frame
MIN_SURFACE_PX = 200
#: the paper's Table II (overall, with its per-target NT gains where it gives them)
PAPER = {"T": 0.925, "NT_without_ntm": 0.915, "NT_with_ntm": 0.957}
BACKENDS = ("geometric", "gt-boxes")
PRECISIONS = ("fp32", "int8")
#: the per-mask IoU with fp32 that an int8 default needs (issue 20)
AGREEMENT_IOU = 0.97


class _Nothing:
    """A detector that finds nothing: a frame where the real one found no target is scored
    as an empty target mask (T 0, every object unlit)."""

    name = "nothing"

    def detect(
        self, frame: RgbdFrame, phrase: str, box_threshold: float, role: str = ""
    ) -> list[Any]:
        return []


class _Recording:
    """A segmenter that keeps every mask it decodes, keyed by the box and its prompts."""

    def __init__(self, inner: Any):
        self.inner = inner
        self.masks: dict[tuple[float, ...], NDArray[np.bool_]] = {}

    def encode(self, image_rgb: NDArray[np.uint8]) -> Any:
        return self.inner.encode(image_rgb)

    def decode(self, emb: Any, det: Any) -> NDArray[np.bool_]:
        m: NDArray[np.bool_] = self.inner.decode(emb, det)
        self.masks[(*det.box_xyxy, *det.points_xy.ravel().tolist())] = m
        return m


@dataclass(frozen=True)
class FrameSpec:
    target: str
    pose: int
    objects: tuple[str, ...]
    T_base_camera: NDArray[np.float64]
    seed: int


def camera_poses(
    look_at: tuple[float, float, float], n: int, rng: np.random.Generator, reach_m: float = 1.15
) -> list[NDArray[np.float64]]:
    """``n`` wrist-camera poses around the robot's side of the target: 0.45 to 0.8 m from
    it, 35 to 70 degrees above it, within 50 degrees of the direction to the arm base, the
    eye within ``reach_m`` of the base and at least 0.25 m from its axis."""
    from planning.capture import look_at as look

    c = np.asarray(look_at, np.float64)
    home = np.arctan2(-c[1], -c[0])
    out: list[NDArray[np.float64]] = []
    while len(out) < n:
        az = home + np.radians(rng.uniform(-50, 50))
        el = np.radians(rng.uniform(35, 70))
        r = rng.uniform(0.45, 0.8)
        eye = c + r * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        if np.linalg.norm(eye) > reach_m or np.linalg.norm(eye[:2]) < 0.25:
            continue
        aim = c + np.r_[rng.uniform(-0.06, 0.06, 2), 0.0]
        out.append(look(tuple(eye), tuple(aim)))
    return out


def protocol(seed: int = 0, quick: bool = False, poses: int | None = None) -> list[FrameSpec]:
    """The frames of the protocol, in a fixed order; the same seed gives the same frames.
    ``poses``: the first that many poses of each target (the full protocol's first frames:
    a subset of the same frames, for a shorter run)."""
    from drivers.sim_scenes import TARGETS

    specs = []
    for ti, (name, build) in enumerate(TARGETS.items()):
        t = build()
        rng = np.random.default_rng([seed, ti])
        cams = camera_poses(t.look_at, 1 if quick else POSES_PER_TARGET, rng)
        for pi, pose in enumerate(cams):
            for n in OBJECT_COUNTS:
                names = tuple(str(x) for x in rng.choice(t.objects, n, replace=False))
                if poses is None or pi < poses:
                    specs.append(FrameSpec(name, pi, names, pose, int(rng.integers(2**31))))
                else:
                    rng.integers(2**31)  # the same draws: the frames stay the full run's
    return specs


@dataclass(frozen=True)
class Rendered:
    frame: RgbdFrame
    instances: NDArray[np.int32]  # (H, W), 1 + index into parts, 0 background
    parts: tuple[Any, ...]  # the SceneObjects rendered
    surfaces: dict[str, NDArray[np.bool_]]  # target surface name -> visible pixels
    objects: dict[str, NDArray[np.bool_]]  # object name -> visible pixels


def render(spec: FrameSpec) -> Rendered:
    from drivers.sim_camera import TARGET, SimulatedCamera
    from drivers.sim_scenes import OBJECT0, TARGETS, place_objects

    from drivers.sim_camera import d435_intrinsics

    t = TARGETS[spec.target]()
    rng = np.random.default_rng(spec.seed)
    k = d435_intrinsics()
    T_cam_base = np.linalg.inv(spec.T_base_camera)

    def in_view(p: NDArray[np.float64]) -> bool:  # the paper put its objects in the picture
        c = T_cam_base[:3, :3] @ p + T_cam_base[:3, 3]
        if c[2] <= 0.1:
            return False
        u, v = k.fx * c[0] / c[2] + k.cx, k.fy * c[1] / c[2] + k.cy
        return bool(0.12 * k.width < u < 0.88 * k.width and 0.12 * k.height < v < 0.88 * k.height)

    objs = place_objects(t, list(spec.objects), rng, in_view)
    scene = [*t.parts, *objs]
    cam = SimulatedCamera(scene=scene, T_base_camera=spec.T_base_camera, seed=spec.seed)
    frame = cam.capture()
    inst = cam.last_instances
    if inst is None:  # capture() always sets it
        raise RuntimeError("the simulated camera gave no instance image")
    surfaces: dict[str, NDArray[np.bool_]] = {}
    objects: dict[str, NDArray[np.bool_]] = {}
    for i, o in enumerate(scene):
        m = inst == i + 1
        if o.label == TARGET:
            surfaces[o.surface] = surfaces.get(o.surface, np.zeros_like(m)) | m
        elif o.label >= OBJECT0:
            objects[o.name] = m
    return Rendered(frame, inst, tuple(scene), surfaces, objects)


class GroundTruthBoxes:
    """A detector answering from ground truth: target surfaces for the target pass, the
    objects for the fine and non-target passes; score 1. The prompt's words are ignored."""

    name = "gt-boxes"

    def __init__(self, r: Rendered):
        self._r = r

    @staticmethod
    def _boxes(mask: NDArray[np.bool_], phrase: str) -> list[Any]:
        from perception.detection import Detection

        n, _, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
        out = []
        for x, y, w, h, area in stats[1:]:
            if area >= MIN_VISIBLE_PX:
                out.append(Detection((float(x), float(y), float(x + w), float(y + h)), 1.0, phrase))
        return out

    def detect(
        self,
        frame: RgbdFrame,
        phrase: str,
        box_threshold: float,
        role: Literal["target", "fine", "nontarget"] = "target",
    ) -> list[Any]:
        if role == "target":
            return [d for m in self._r.surfaces.values() for d in self._boxes(m, phrase)]
        out = []
        for m in self._r.objects.values():
            ys, xs = np.nonzero(m)
            if len(xs) >= MIN_VISIBLE_PX:  # one box per object, around all its visible pieces
                from perception.detection import Detection

                out.append(
                    Detection(
                        (
                            float(xs.min()),
                            float(ys.min()),
                            float(xs.max() + 1),
                            float(ys.max() + 1),
                        ),
                        1.0,
                        phrase,
                    )
                )
        return out


@dataclass
class FrameScore:
    target: str
    pose: int
    objects: tuple[str, ...]
    backend: str
    T: float
    T_without_ntm: float
    nt_with: dict[str, bool] = field(default_factory=dict)
    nt_without: dict[str, bool] = field(default_factory=dict)
    nt_with_strict: dict[str, bool] = field(default_factory=dict)
    nt_without_strict: dict[str, bool] = field(default_factory=dict)
    scored: bool = True  # False when no target surface was in view


def judged_pixels(obj: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """The pixels of an object that NT judges: more than RIM_PX inside its silhouette, or all
    of them for a thin object (see the module docstring)."""
    d = cv2.distanceTransform(np.pad(obj, 1).astype(np.uint8), cv2.DIST_L2, 3)[1:-1, 1:-1]
    core = d > RIM_PX
    return core if core.sum() >= MIN_VISIBLE_PX else obj


def score(
    r: Rendered, target_with: NDArray[np.bool_], target_without: NDArray[np.bool_]
) -> tuple[float | None, float | None, dict[str, bool], dict[str, bool]]:
    """(T with NTM, T without, NT per object with, NT per object without) of one frame."""

    def t_of(mask: NDArray[np.bool_]) -> float | None:
        vals = [
            float((mask & s).sum() >= 0.5 * s.sum())
            for s in r.surfaces.values()
            if s.sum() >= MIN_SURFACE_PX
        ]
        return float(np.mean(vals)) if vals else None

    cores = {name: judged_pixels(m) for name, m in r.objects.items() if m.sum() >= MIN_VISIBLE_PX}

    def nt_of(mask: NDArray[np.bool_]) -> dict[str, bool]:
        return {name: int((mask & c).sum()) <= NT_TOLERANCE_PX for name, c in cores.items()}

    return t_of(target_with), t_of(target_without), nt_of(target_with), nt_of(target_without)


def nt_strict(r: Rendered, mask: NDArray[np.bool_]) -> dict[str, bool]:
    """The paper's NT rule as written, per object appearance: True only when none of its
    visible pixels is in ``mask`` (no rim left out, no pixel allowance). The appearances are
    those of :func:`score` (at least ``MIN_VISIBLE_PX`` visible pixels)."""
    return {
        name: not bool((mask & m).any())
        for name, m in r.objects.items()
        if m.sum() >= MIN_VISIBLE_PX
    }


def _tile(
    r: Rendered, mask: NDArray[np.bool_], caption: str, failed: set[str]
) -> NDArray[np.uint8]:
    tint = cv2.cvtColor(r.frame.color, cv2.COLOR_RGB2BGR).astype(np.float64)
    tint[mask] = tint[mask] * 0.5 + np.array([60, 200, 60]) * 0.5
    for name, m in r.objects.items():  # the judged pixels of an object the mask covers, in red
        if name in failed:
            lit = mask & judged_pixels(m)
            tint[lit] = (0, 0, 255)
    img: NDArray[np.uint8] = tint.astype(np.uint8)
    for name, m in r.objects.items():
        cs, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(img, cs, -1, (0, 0, 255) if name in failed else (255, 200, 0), 2)
    for s in r.surfaces.values():
        cs, _ = cv2.findContours(s.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(img, cs, -1, (255, 255, 255), 1)
    img = np.asarray(cv2.resize(img, (320, 240), interpolation=cv2.INTER_AREA), np.uint8)
    cv2.rectangle(img, (0, 0), (320, 18), (0, 0, 0), -1)
    cv2.putText(
        img, caption[:52], (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (255, 255, 255), 1, cv2.LINE_AA
    )
    return img


def _montage(tiles: list[NDArray[np.uint8]], cols: int = 4) -> NDArray[np.uint8]:
    if not tiles:
        return np.zeros((240, 320, 3), np.uint8)
    while len(tiles) % cols:
        tiles.append(np.zeros_like(tiles[0]))
    return np.vstack([np.hstack(tiles[i : i + cols]) for i in range(0, len(tiles), cols)])


def evaluate(
    cfg: Any,
    quick: bool = False,
    seed: int = 0,
    backends: tuple[str, ...] = BACKENDS,
    progress: Callable[[str], None] | None = None,
    precisions: tuple[str, ...] = (),
    poses: int | None = None,
) -> tuple[dict[str, Any], dict[str, NDArray[np.uint8]]]:
    """Run the protocol; the result (rows, overall, per-frame records) and sample figures.

    ``precisions``: the segmenter's, each scored as its own backend (see the module
    docstring); empty: the config's only, backends named plainly."""
    from app.models import build_segmenter
    from app.perceive import PerceptionStack, perceive
    from drivers.sim_scenes import TARGETS
    from perception.geometric import GeometricDetector

    say = progress or (lambda _s: None)
    precs = precisions or (cfg.perception.segmenter.precision,)
    segs = {p: build_segmenter(cfg.perception.segmenter, p) for p in precs}

    def label(b: str, p: str) -> str:
        return b if not precisions else f"{b} ({p})"

    labels = tuple(label(b, p) for b in backends for p in precs)
    agreement: dict[str, dict[str, list[float]]] = {}
    geometric = GeometricDetector(cfg.perception.detector.geometric)
    specs = protocol(seed, quick, poses)
    prompts = {name: build().prompt for name, build in TARGETS.items()}
    records: list[FrameScore] = []
    # one success (with objects) and one failure per target and backend
    samples: dict[str, dict[str, dict[str, NDArray[np.uint8]]]] = {
        b: {"ok": {}, "fail": {}} for b in labels
    }
    t0 = time.monotonic()
    for k, spec in enumerate(specs):
        r = render(spec)
        embs = {p: segs[p].encode(r.frame.color) for p in precs}
        first: dict[tuple[float, ...], NDArray[np.bool_]] = {}
        for b, p in ((b, p) for b in backends for p in precs):
            det = geometric if b == "geometric" else GroundTruthBoxes(r)
            rec_seg = _Recording(segs[p])
            try:
                res = perceive(
                    r.frame,
                    prompts[spec.target],
                    PerceptionStack(det, cast(Any, rec_seg)),  # perceive: encode/decode only
                    cfg,
                    embedding=embs[p],
                )
            except PerceptionError:  # the detector found no target: nothing lit, T = 0
                res = perceive(
                    r.frame,
                    prompts[spec.target],
                    PerceptionStack(_Nothing(), cast(Any, rec_seg)),
                    cfg,
                    embedding=embs[p],
                )
            if p == precs[0]:
                first = rec_seg.masks
            else:  # every mask of this precision against the first's for the same box
                ious = agreement.setdefault(label(b, p), {}).setdefault(spec.target, [])
                for key, m in rec_seg.masks.items():
                    if key in first:
                        u = int((m | first[key]).sum())
                        ious.append(float((m & first[key]).sum()) / u if u else 1.0)
            t_w, t_wo, nt_w, nt_wo = score(r, res.masks.target, res.masks.target_eroded)
            rec = FrameScore(
                spec.target,
                spec.pose,
                spec.objects,
                label(b, p),
                t_w or 0.0,
                t_wo or 0.0,
                nt_w,
                nt_wo,
                nt_strict(r, res.masks.target),
                nt_strict(r, res.masks.target_eroded),
                t_w is not None,
            )
            records.append(rec)
            failed = {n for n, ok in nt_w.items() if not ok}
            good = rec.scored and rec.T == 1.0 and not failed
            bucket = samples[label(b, p)]["ok" if good else "fail"]
            if spec.target not in bucket and (not good or spec.objects):
                why = (
                    "ok"
                    if good
                    else ("T=%.1f" % rec.T)
                    + (f" lit: {', '.join(sorted(failed))}" if failed else "")
                )
                bucket[spec.target] = _tile(
                    r, res.masks.target, f"{spec.target} p{spec.pose} {why}", failed
                )
        if (k + 1) % 20 == 0 or k + 1 == len(specs):
            say(f"{k + 1}/{len(specs)} frames, {time.monotonic() - t0:.0f} s")
    result = tabulate(records, prompts, labels)
    if len(precs) > 1:
        result["agreement"] = {
            lab: {
                "against": precs[0],
                "iou_required": AGREEMENT_IOU,
                **_agree([v for vs in by_t.values() for v in vs]),
                "targets": {t: _agree(vs) for t, vs in by_t.items()},
            }
            for lab, by_t in agreement.items()
        }
    result["protocol"] = {
        "seed": seed,
        "quick": quick,
        "frames": len(specs),
        "poses_per_target": 1 if quick else (poses or POSES_PER_TARGET),
        "object_counts": list(OBJECT_COUNTS),
        "precisions": list(precs),
        "nt_tolerance_px": NT_TOLERANCE_PX,
        "min_visible_px": MIN_VISIBLE_PX,
        "seconds": round(time.monotonic() - t0, 1),
    }
    result["frames"] = [
        {
            "target": x.target,
            "pose": x.pose,
            "objects": list(x.objects),
            "backend": x.backend,
            "T": x.T if x.scored else None,
            "T_without_ntm": x.T_without_ntm if x.scored else None,
            "NT_with_ntm": x.nt_with,
            "NT_without_ntm": x.nt_without,
            "NT_with_ntm_strict": x.nt_with_strict,
            "NT_without_ntm_strict": x.nt_without_strict,
        }
        for x in records
    ]
    blank = np.zeros((240, 320, 3), np.uint8)
    figs = {
        b: _montage(
            [samples[b][k].get(t, blank) for k in ("ok", "fail") for t in prompts],
            cols=len(prompts),
        )
        for b in labels
    }
    return result, figs


def _agree(ious: list[float]) -> dict[str, Any]:
    a = np.asarray(ious, np.float64)
    if not len(a):
        return {"masks": 0}
    return {
        "masks": len(a),
        "iou_min": round(float(a.min()), 4),
        "iou_p5": round(float(np.percentile(a, 5)), 4),
        "iou_mean": round(float(a.mean()), 4),
        "share_at_least_required": round(float((a >= AGREEMENT_IOU).mean()), 4),
    }


def tabulate(
    records: list[FrameScore], prompts: dict[str, str], backends: tuple[str, ...]
) -> dict[str, Any]:
    def mean(vals: list[bool]) -> float | None:
        return round(float(np.mean(vals)), 4) if vals else None

    def agg(rs: list[FrameScore]) -> dict[str, Any]:
        scored = [x for x in rs if x.scored]
        with_ = [v for x in rs for v in x.nt_with.values()]
        without = [v for x in rs for v in x.nt_without.values()]
        return {
            "frames": len(rs),
            "frames_scored": len(scored),
            "appearances": len(with_),
            "T": round(float(np.mean([x.T for x in scored])), 4) if scored else None,
            "T_without_ntm": round(float(np.mean([x.T_without_ntm for x in scored])), 4)
            if scored
            else None,
            "NT_without_ntm": mean(without),
            "NT_with_ntm": mean(with_),
            "NT_without_ntm_strict": mean([v for x in rs for v in x.nt_without_strict.values()]),
            "NT_with_ntm_strict": mean([v for x in rs for v in x.nt_with_strict.values()]),
        }

    rows = []
    for target, prompt in prompts.items():
        for b in backends:
            rs = [x for x in records if x.target == target and x.backend == b]
            if rs:
                rows.append({"target": target, "prompt": prompt, "backend": b, **agg(rs)})
    overall = {b: agg([x for x in records if x.backend == b]) for b in backends}
    return {"rows": rows, "overall": overall, "paper": PAPER, "objects": lit_counts(records)}


def lit_counts(records: list[FrameScore]) -> dict[str, dict[str, dict[str, int]]]:
    """Per backend and object: its appearances and how many of them the target mask (with
    the non-target mask) lit, by the tolerant and by the strict rule (issue 20 asks the
    clear water bottle and the clear oxygen tube lit in at most 10% of their appearances)."""
    out: dict[str, dict[str, dict[str, int]]] = {}
    for x in records:
        per = out.setdefault(x.backend, {})
        for name, ok in x.nt_with.items():
            c = per.setdefault(name, {"appearances": 0, "lit": 0, "lit_strict": 0})
            c["appearances"] += 1
            c["lit"] += int(not ok)
            c["lit_strict"] += int(not x.nt_with_strict.get(name, ok))
    return {b: dict(sorted(per.items())) for b, per in out.items()}


def markdown(result: dict[str, Any]) -> str:
    def pct(v: float | None) -> str:
        return "-" if v is None else f"{100 * v:.1f}%"

    p = result["protocol"]
    counts = ", ".join(map(str, p["object_counts"]))
    lines = [
        "# uvd on the simulated hospital scenes (the paper's Table II protocol)",
        "",
        f"{p['frames']} frames ({p['poses_per_target']} poses per target, {counts} objects "
        f"per pose), seed {p['seed']}; {p['seconds']} s. NT: tolerant (pixels within "
        f"{RIM_PX} px of an object's silhouette not judged, at most {p['nt_tolerance_px']} "
        "px of the rest covered) / strict (the paper's rule as written: no visible pixel of "
        "the object in the target mask).",
        "",
        "| target | prompt | backend | frames | objects | T | NT without NTM "
        "(tolerant / strict) | NT with NTM (tolerant / strict) |",
        "|---|---|---|---:|---:|---:|---:|---:|",
    ]

    def nt(r: dict[str, Any], k: str) -> str:
        return f"{pct(r[k])} / {pct(r.get(k + '_strict'))}"

    for r in result["rows"]:
        lines.append(
            f"| {r['target']} | '{r['prompt']}' | {r['backend']} | {r['frames']} | "
            f"{r['appearances']} | {pct(r['T'])} | {nt(r, 'NT_without_ntm')} | "
            f"{nt(r, 'NT_with_ntm')} |"
        )
    for b, o in result["overall"].items():
        lines.append(
            f"| **overall** | | {b} | {o['frames']} | {o['appearances']} | {pct(o['T'])} | "
            f"{nt(o, 'NT_without_ntm')} | {nt(o, 'NT_with_ntm')} |"
        )
    pp = result["paper"]
    lines.append(
        f"| *paper (real images, Grounding DINO + SAM)* | | | 400 | 600 | {pct(pp['T'])} | "
        f"{pct(pp['NT_without_ntm'])} | {pct(pp['NT_with_ntm'])} |"
    )
    lines += [
        "",
        "Samples: `samples_<backend>.png`, one column per target (top: a success; bottom: a "
        "failure; green tint: the target mask; red outline and fill: an object and its pixels "
        "the target mask covers).",
    ]
    for b, per in result.get("objects", {}).items():
        lines += [
            "",
            f"Objects lit ({b}, with the non-target mask; tolerant / strict): "
            + ", ".join(
                f"{n} {c['lit']} / {c['lit_strict']} of {c['appearances']}" for n, c in per.items()
            )
            + ".",
        ]
    for lab, a in result.get("agreement", {}).items():
        if not a.get("masks"):
            continue
        lines += [
            "",
            f"Masks of {lab} against {a['against']} for the same boxes: {a['masks']} masks, "
            f"IoU min {a['iou_min']:.3f}, 5th percentile {a['iou_p5']:.3f}, mean "
            f"{a['iou_mean']:.3f}; {100 * a['share_at_least_required']:.1f}% at >= "
            f"{a['iou_required']} (by target: "
            + ", ".join(
                f"{t} min {v['iou_min']:.3f}" for t, v in a["targets"].items() if v.get("masks")
            )
            + ").",
        ]
    return "\n".join(lines) + "\n"


def run(
    cfg: Any,
    out: Path,
    quick: bool,
    as_json: bool,
    seed: int,
    backends: tuple[str, ...],
    say: Callable[[str], None],
    precisions: tuple[str, ...] = (),
    poses: int | None = None,
) -> int:
    from app.perceive import OutputDir

    od = OutputDir(out)
    try:
        result, figs = evaluate(cfg, quick, seed, backends, say, precisions, poses)
        od.write_json("results.json", result)
        od.path("table.md").write_text(markdown(result))
        for b, img in figs.items():
            od.write_png(f"samples_{re.sub(r'[^a-z0-9-]+', '_', b).strip('_')}.png", img)
        od.commit()
    except BaseException:
        od.abort()
        raise
    if as_json:
        keys = ("rows", "overall", "paper", "objects", "agreement")
        print(json.dumps({k: result[k] for k in keys if k in result}))
    else:
        print(markdown(result))
        print(out)
    return 0
