"""The perception stage of a run: detector + segmenter + mask algebra + clouds, timed."""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from app.config import UvdConfig, config_as_dict, resolve_path
from app.models import sha256_file
from perception.clouds import Cloud, mask_to_cloud
from perception.detection import Detection, DetectionRole, Detector, dedupe, split_phrases
from perception.geometric import GeometricDetector
from perception.masks import MaskSet, combine_masks, dose_mask
from perception.segmenter import ImageEmbedding, SamSegmenter
from uvd import __version__
from uvd.procs import pid_alive
from uvd.errors import ConfigError, PerceptionError
from uvd.frame import RgbdFrame

#: Boxes of one pass overlapping more than this are decoded once (Grounded-SAM uses 0.8).
DEDUPE_IOU = 0.8

Progress = Callable[[str], None]


@dataclass
class PerceptionStack:
    """The models of perception, built once and reused for every frame."""

    detector: Detector
    segmenter: SamSegmenter
    model_files: dict[str, Path] = field(default_factory=dict)

    def info(self) -> StackInfo:
        return StackInfo(self.detector.name, dict(self.model_files))


@dataclass(frozen=True)
class StackInfo:
    """What a perception summary says about the models (picklable: the stack may live in
    another process, app.perception_process)."""

    detector_name: str
    model_files: dict[str, Path] = field(default_factory=dict)


def build_stack(cfg: UvdConfig) -> PerceptionStack:
    pc = cfg.perception
    files: dict[str, Path] = {}
    detector: Detector
    if pc.detector.backend == "geometric":
        detector = GeometricDetector(pc.detector.geometric)
    else:
        from perception.grounding_dino import GroundingDinoDetector

        g = pc.detector.grounding_dino
        mp, vp = resolve_path(g.model_path), resolve_path(g.vocab_path)
        detector = GroundingDinoDetector(g, mp, vp)
        files.update(detector_model=mp, detector_vocab=vp)
    from app.models import build_segmenter

    seg = build_segmenter(pc.segmenter)  # at perception.segmenter.precision
    files.update(segmenter_encoder=seg.encoder_path, segmenter_decoder=seg.decoder_path)
    return PerceptionStack(detector=detector, segmenter=seg, model_files=files)


@dataclass(frozen=True)
class PerceptionResult:
    frame: RgbdFrame
    prompt: str
    target_detections: tuple[Detection, ...]
    fine_detections: tuple[Detection, ...]
    nontarget_detections: tuple[Detection, ...]
    masks: MaskSet
    target_cloud: Cloud
    nontarget_cloud: Cloud
    stages_ms: dict[str, float]
    #: (R, 3) the rim the target mask's erosion cut off, less detected objects, in the target
    #: cloud's frame (perception.masks.dose_mask): the dose's surface beside the target
    #: (app.select_stage.dose_points); None: none computed
    rim_points: NDArray[np.float64] | None = None

    @property
    def total_ms(self) -> float:
        return float(sum(self.stages_ms.values()))


def perceive(
    frame: RgbdFrame,
    prompt: str,
    stack: PerceptionStack,
    cfg: UvdConfig,
    progress: Progress | None = None,
    embedding: ImageEmbedding | None = None,
) -> PerceptionResult:
    """Two detector + segmenter passes, the paper's mask algebra, and the two clouds.

    ``embedding``: the segmenter's encoding of ``frame.color`` when the caller has it already
    (``uvd eval`` runs several detectors on one frame), else it is computed here."""
    mc = cfg.perception.masks
    phrases = split_phrases(prompt)
    if not phrases:
        raise PerceptionError("the prompt is empty; give the target, e.g. --prompt 'white table'")
    stages: dict[str, float] = {}
    say = progress or (lambda _s: None)

    def timed(name: str, fn: Callable[[], Any]) -> Any:
        say(name)
        t0 = time.perf_counter()
        out = fn()
        stages[name] = (time.perf_counter() - t0) * 1e3
        return out

    det = stack.detector

    def detect(prompt_: str, threshold: float, role: DetectionRole) -> list[Detection]:
        found = [
            d for p in split_phrases(prompt_) for d in det.detect(frame, p, threshold, role=role)
        ]
        return dedupe(found, DEDUPE_IOU)

    targets = timed("detect_target", lambda: detect(prompt, mc.target_box_threshold, "target"))
    fines = timed("detect_fine", lambda: detect(mc.fine_prompt, mc.fine_box_threshold, "fine"))
    objects = timed(
        "detect_nontarget",
        lambda: detect(mc.nontarget_prompt, mc.nontarget_box_threshold, "nontarget"),
    )
    emb = (
        embedding
        if embedding is not None
        else timed("encode", lambda: stack.segmenter.encode(frame.color))
    )
    decoded: dict[tuple[float, ...], NDArray[np.bool_]] = {}

    def decode_all(ds: list[Detection]) -> list[NDArray[np.bool_]]:
        out = []
        for d in ds:  # a box asked for by two passes is decoded once
            if not d.segment and d.mask is not None:  # the detector's pixels are the answer
                out.append(with_own_pixels(np.zeros((frame.height, frame.width), bool), d))
                continue
            key = (*d.box_xyxy, *d.points_xy.ravel().tolist())
            if key not in decoded:
                decoded[key] = stack.segmenter.decode(emb, d)
            out.append(with_own_pixels(decoded[key], d))
        return out

    def with_own_pixels(m: NDArray[np.bool_], d: Detection) -> NDArray[np.bool_]:
        """The segmenter's mask OR the detector's own pixels for the box (``Detection.mask``:
        a rail's bars, an object found by depth), when it gives them."""
        if d.within is not None:
            if d.within.shape != m.shape:
                raise PerceptionError(
                    f"{stack.detector.name}: a detection's region is {d.within.shape[1]}x"
                    f"{d.within.shape[0]} px, the frame {m.shape[1]}x{m.shape[0]}"
                )
            m = m & d.within
        if d.mask is None:
            return m
        if d.mask.shape != m.shape:
            raise PerceptionError(
                f"{stack.detector.name}: a detection's mask is {d.mask.shape[1]}x"
                f"{d.mask.shape[0]} px, the frame {m.shape[1]}x{m.shape[0]}"
            )
        return m | d.mask

    t_masks = timed("decode_target", lambda: decode_all(targets))
    f_masks = timed("decode_fine", lambda: decode_all(fines))
    o_masks = timed("decode_nontarget", lambda: decode_all(objects))
    masks: MaskSet = timed(
        "masks",
        lambda: combine_masks(
            (frame.height, frame.width),
            t_masks,
            [d.score for d in targets],
            f_masks,
            [d.score for d in fines],
            mc,
            o_masks,
            [d.score for d in objects],
        ),
    )
    cc = cfg.perception.clouds
    rim = (  # the dose's rim only where the dose asks for it (planning.dose.surface)
        dose_mask(masks.target_raw, masks.target, masks.object_mask, mc.target_erode_px)
        if cfg.planning.dose.surface == "segmented"
        else np.zeros_like(masks.target)
    )
    tc, ntc, rc = timed(
        "clouds",
        lambda: (
            mask_to_cloud(frame, masks.target, cc),
            mask_to_cloud(frame, masks.nontarget, cc),
            mask_to_cloud(frame, rim, cc),
        ),
    )
    return PerceptionResult(
        frame=frame,
        prompt=prompt,
        target_detections=tuple(targets),
        fine_detections=tuple(fines),
        nontarget_detections=tuple(objects),
        masks=masks,
        target_cloud=tc,
        nontarget_cloud=ntc,
        stages_ms=stages,
        rim_points=rc.points,
    )


@dataclass(frozen=True)
class ScoutClouds:
    """A view's target and the rest of what it saw, from depth alone (no segmenter): what
    choosing the next view needs while the view's full perception runs (app.multiview)."""

    target_cloud: Cloud
    nontarget_cloud: Cloud
    ms: float


def scout(frame: RgbdFrame, prompt: str, stack: PerceptionStack, cfg: UvdConfig) -> ScoutClouds:
    """The geometric detector's target surface in ``frame`` (its parts, less the objects on
    it, eroded as the mask algebra erodes the target) and every other pixel with depth: tens
    of ms where the segmenter's encoder takes seconds. Only a ``geometric`` detector scouts
    (:class:`PerceptionError` otherwise); the full perception of the frame still decides
    what is cleaned, the scout only where to look next."""
    from perception.masks import erode
    from perception.vocabulary import require_kind

    det = stack.detector
    if not isinstance(det, GeometricDetector):
        raise PerceptionError(f"the {det.name} detector cannot scout a view (geometric only)")
    phrases = split_phrases(prompt)
    if not phrases:
        raise PerceptionError("the prompt is empty; give the target, e.g. --prompt 'white table'")
    t0 = time.perf_counter()
    g = det.scene(frame, require_kind(phrases[0]))
    target = np.zeros((frame.height, frame.width), bool)
    for part in g.parts or (g.surface,):
        target |= part
    if g.within is not None:
        target &= g.within
    for o in g.objects:
        target &= ~o.mask
    target = erode(target, cfg.perception.masks.target_erode_px)
    cc = cfg.perception.clouds
    tc, nc = mask_to_cloud(frame, target, cc), mask_to_cloud(frame, ~target, cc)
    return ScoutClouds(tc, nc, (time.perf_counter() - t0) * 1e3)


def summary(result: PerceptionResult, stack: StackInfo, cfg: UvdConfig) -> dict[str, Any]:
    def dets(ds: tuple[Detection, ...]) -> list[dict[str, Any]]:
        return [
            {
                "phrase": d.phrase,
                "score": round(d.score, 4),
                "box_xyxy": [round(v, 1) for v in d.box_xyxy],
            }
            for d in ds
        ]

    k = result.frame.intrinsics
    return {
        "uvd_version": __version__,
        "input": result.frame.source,
        "prompt": result.prompt,
        "detector": stack.detector_name,
        "frame": {
            "width": result.frame.width,
            "height": result.frame.height,
            "intrinsics": {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy},
            "points_frame": result.target_cloud.frame_name,
            "valid_depth_px": int(result.frame.valid_depth().sum()),
        },
        "counts": {
            "target_points": len(result.target_cloud),
            "nontarget_points": len(result.nontarget_cloud),
            "target_mask_px": int(result.masks.target.sum()),
            "nontarget_mask_px": int(result.masks.nontarget.sum()),
            "target_boxes": len(result.target_detections),
            "fine_boxes": len(result.fine_detections),
            "fine_masks_kept": len(result.masks.fine_kept),
            "nontarget_boxes": len(result.nontarget_detections),
        },
        "detections": {
            "target": dets(result.target_detections),
            "fine": dets(result.fine_detections),
            "nontarget": dets(result.nontarget_detections),
        },
        "timings_ms": {
            **{k2: round(v, 2) for k2, v in result.stages_ms.items()},
            "total": round(result.total_ms, 2),
        },
        "model_files": {
            name: {"path": str(p), "sha256": sha256_file(p)}
            for name, p in stack.model_files.items()
        },
        "parameters": config_as_dict(cfg),
    }


def _stage_pid(name: str) -> int | None:
    tail = name.rsplit("-", 1)[-1]
    return int(tail) if tail.isdigit() else None


class OutputDir:
    """An output folder written as one piece: files go into a staging folder beside it
    (``.<name>.partial-<pid>``), and :meth:`commit` makes the complete folder appear with one
    rename. A folder already there is swapped out (``.<name>.old-<pid>``) and what it holds
    that this write does not replace (a ``plan/`` inside a perception folder) is moved into
    the new one, then the old one is removed.

    Created before any work, so an unwritable place is found first (ConfigError, exit 2).
    Leftovers of an interrupted write (a process killed while staging) are cleaned up here, at
    the next write to the same folder: a stage is removed, a swapped-out old folder is put back
    (if the new one never appeared) or merged.
    """

    def __init__(self, out: Path):
        self.out = Path(os.path.abspath(out))
        where = f"--out {out}"
        if self.out.exists() and not self.out.is_dir():
            raise ConfigError(f"{where}: exists and is not a folder")
        if self.out == Path.cwd() or self.out in Path.cwd().parents or self.out == Path.home():
            raise ConfigError(f"{where}: is the working or home folder; name a folder for outputs")
        parent = self.out.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise ConfigError(f"{where}: cannot create the output folder ({e.strerror})") from None
        if self.out.is_dir() and any(self.out.iterdir()) and not os.access(self.out, os.W_OK):
            raise ConfigError(f"{where}: the folder is not writable")
        self._clean_leftovers()
        self.stage = parent / f".{self.out.name}.partial-{os.getpid()}"
        shutil.rmtree(self.stage, ignore_errors=True)
        try:
            self.stage.mkdir()
        except OSError as e:
            raise ConfigError(
                f"{where}: cannot write in {parent} ({e.strerror}); choose a writable folder"
            ) from None

    def _clean_leftovers(self) -> None:
        parent, name = self.out.parent, self.out.name
        legacy = list(self.out.glob(".partial-*")) if self.out.is_dir() else []
        for d in [*parent.glob(f".{name}.partial-*"), *legacy]:
            pid = _stage_pid(d.name)
            if pid is not None and pid != os.getpid() and not pid_alive(pid):
                shutil.rmtree(d, ignore_errors=True)
        for d in parent.glob(f".{name}.old-*"):
            pid = _stage_pid(d.name)
            if pid is None or pid == os.getpid() or pid_alive(pid):
                continue
            if not self.out.exists():
                os.replace(d, self.out)  # the new folder never appeared: the old one is back
            else:
                self._merge_back(d)

    def _merge_back(self, old: Path) -> None:
        for e in old.iterdir():
            if not (self.out / e.name).exists() and not e.name.startswith(".partial-"):
                os.replace(e, self.out / e.name)
        shutil.rmtree(old, ignore_errors=True)

    def path(self, name: str) -> Path:
        return self.stage / name

    def write_png(self, name: str, img: np.ndarray) -> None:
        if not cv2.imwrite(str(self.path(name)), img):
            raise PerceptionError(f"{self.out / name}: could not be written")

    def write_json(self, name: str, data: Any) -> None:
        self.path(name).write_text(json.dumps(data, indent=2) + "\n")

    def commit(self) -> None:
        """The complete folder in place with one rename."""
        if self.out.is_dir() and not any(self.out.iterdir()):
            self.out.rmdir()
        if not self.out.exists():
            os.replace(self.stage, self.out)
            return
        old = self.out.parent / f".{self.out.name}.old-{os.getpid()}"
        os.replace(self.out, old)
        os.replace(self.stage, self.out)
        self._merge_back(old)

    def abort(self) -> None:
        shutil.rmtree(self.stage, ignore_errors=True)


def write_perception(result: PerceptionResult, out: OutputDir, overlay_bgr: np.ndarray) -> None:
    m = result.masks
    out.write_png("overlay.png", overlay_bgr)
    out.write_png("target_mask.png", (m.target.astype(np.uint8) * 255))
    out.write_png("nontarget_mask.png", (m.nontarget.astype(np.uint8) * 255))
    np.save(out.path("target_points.npy"), result.target_cloud.points)
    np.save(out.path("nontarget_points.npy"), result.nontarget_cloud.points)
