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
from perception.masks import MaskSet, combine_masks
from perception.segmenter import ImageEmbedding, SamSegmenter
from uvd import __version__
from uvd.errors import PerceptionError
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
    enc, dec = resolve_path(pc.segmenter.encoder_path), resolve_path(pc.segmenter.decoder_path)
    seg = SamSegmenter(enc, dec, pc.segmenter.num_threads)
    files.update(segmenter_encoder=enc, segmenter_decoder=dec)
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
            key = (*d.box_xyxy, *d.points_xy.ravel().tolist())
            if key not in decoded:
                decoded[key] = stack.segmenter.decode(emb, d)
            out.append(decoded[key])
        return out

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
    tc, ntc = timed(
        "clouds",
        lambda: (mask_to_cloud(frame, masks.target, cc), mask_to_cloud(frame, masks.nontarget, cc)),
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
    )


def summary(result: PerceptionResult, stack: PerceptionStack, cfg: UvdConfig) -> dict[str, Any]:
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
        "detector": stack.detector.name,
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


class OutputDir:
    """Writes files into a staging folder, then moves each into place: no half-written file."""

    def __init__(self, out: Path):
        self.out = out
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise PerceptionError(
                f"{out}: cannot create the output folder ({e.strerror})"
            ) from None
        self.stage = out / f".partial-{os.getpid()}"
        self.stage.mkdir(exist_ok=True)

    def path(self, name: str) -> Path:
        return self.stage / name

    def write_png(self, name: str, img: np.ndarray) -> None:
        if not cv2.imwrite(str(self.path(name)), img):
            raise PerceptionError(f"{self.out / name}: could not be written")

    def write_json(self, name: str, data: Any) -> None:
        self.path(name).write_text(json.dumps(data, indent=2) + "\n")

    def commit(self) -> None:
        for f in sorted(self.stage.iterdir()):
            f.replace(self.out / f.name)
        self.stage.rmdir()

    def abort(self) -> None:
        shutil.rmtree(self.stage, ignore_errors=True)


def write_perception(result: PerceptionResult, out: OutputDir, overlay_bgr: np.ndarray) -> None:
    m = result.masks
    out.write_png("overlay.png", overlay_bgr)
    out.write_png("target_mask.png", (m.target.astype(np.uint8) * 255))
    out.write_png("nontarget_mask.png", (m.nontarget.astype(np.uint8) * 255))
    np.save(out.path("target_points.npy"), result.target_cloud.points)
    np.save(out.path("nontarget_points.npy"), result.nontarget_cloud.points)
