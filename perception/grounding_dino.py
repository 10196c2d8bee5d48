"""Grounding DINO through ONNX Runtime, over the Hugging Face export contract.

Contract (``shared/notes/models.md``): inputs ``pixel_values`` f32 [B,3,H,W], ``input_ids``,
``token_type_ids``, ``attention_mask`` i64 [B,L], ``pixel_mask`` i64 [B,H,W]; outputs
``logits`` [B,900,256] (sigmoid gives token probabilities) and ``pred_boxes`` [B,900,4] as
normalised (cx, cy, w, h).

One phrase per pass: that export scores only the first phrase of a caption, and joining
phrases suppresses detections anyway, so a prompt 'string. accessories' is run as two
passes. No weights of this model can be had from a package registry; point
``perception.detector.grounding_dino.model_path`` and ``vocab_path`` at an export you have.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from perception.config import GroundingDinoConfig
from perception.detection import Detection, DetectionRole
from uvd.errors import ModelFileError, PerceptionError
from uvd.frame import RgbdFrame

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)
CLS_ID, SEP_ID, DOT_ID = 101, 102, 1012
INPUT_NAMES = ("pixel_values", "input_ids", "token_type_ids", "attention_mask", "pixel_mask")


def resized_size(h: int, w: int, cfg: GroundingDinoConfig) -> tuple[int, int]:
    """(H, W) the image is resized to: shortest edge to 800, longest at most 1333."""
    if cfg.fixed_size_hw is not None:
        return cfg.fixed_size_hw
    short, long_ = min(h, w), max(h, w)
    scale = cfg.shortest_edge_px / short
    if long_ * scale > cfg.longest_edge_px:
        scale = cfg.longest_edge_px / long_
    return int(round(h * scale)), int(round(w * scale))


def preprocess(image_rgb: NDArray[np.uint8], cfg: GroundingDinoConfig) -> NDArray[np.float32]:
    """Bilinear resize, scale 1/255, ImageNet normalisation: (1, 3, H', W')."""
    h, w = image_rgb.shape[:2]
    nh, nw = resized_size(h, w, cfg)
    img = cv2.resize(image_rgb, (nw, nh), interpolation=cv2.INTER_LINEAR).astype(np.float32) / 255.0
    img = (img - IMAGENET_MEAN) / IMAGENET_STD
    return np.ascontiguousarray(img.transpose(2, 0, 1)[None], dtype=np.float32)


@dataclass(frozen=True)
class Tokens:
    ids: NDArray[np.int64]  # (1, L)
    phrase_positions: NDArray[np.int64]  # positions of the phrase's word pieces in ids


class GroundingDinoDetector:
    """Detector backend ``grounding-dino``."""

    name = "grounding-dino"

    def __init__(self, cfg: GroundingDinoConfig, model_path: Path, vocab_path: Path):
        import onnxruntime as ort
        from tokenizers import BertWordPieceTokenizer

        self.cfg = cfg
        self.model_path, self.vocab_path = Path(model_path), Path(vocab_path)
        hint = (
            "export Grounding DINO to ONNX (e.g. grounding-dino-tiny, Hugging Face contract) "
            "and put model.onnx and its vocab.txt there, "
            "or set perception.detector.grounding_dino.{model,vocab}_path; "
            "or use perception.detector.backend: geometric, which needs no weights"
        )
        if not self.model_path.is_file():
            raise ModelFileError(f"{self.model_path}: Grounding DINO model missing; {hint}")
        if not self.vocab_path.is_file():
            raise ModelFileError(f"{self.vocab_path}: Grounding DINO vocab.txt missing; {hint}")
        try:
            self._tok = BertWordPieceTokenizer(str(self.vocab_path), lowercase=True)
        except Exception as e:
            raise ModelFileError(f"{self.vocab_path}: not a WordPiece vocabulary ({e})") from None
        opts = ort.SessionOptions()
        opts.log_severity_level = 3
        if cfg.num_threads > 0:
            opts.intra_op_num_threads = cfg.num_threads
        try:
            self._sess = ort.InferenceSession(
                str(self.model_path), sess_options=opts, providers=["CPUExecutionProvider"]
            )
        except Exception as e:
            raise ModelFileError(
                f"{self.model_path}: not a loadable ONNX model ({str(e).splitlines()[0]})"
            ) from None
        names = {i.name for i in self._sess.get_inputs()}
        missing = [n for n in INPUT_NAMES if n not in names]
        if missing:
            raise ModelFileError(
                f"{self.model_path}: inputs {sorted(names)} lack {missing}; "
                "expected the Hugging Face "
                f"export contract {list(INPUT_NAMES)}"
            )

    def tokenize(self, phrase: str) -> Tokens:
        """WordPiece ids of ``'<phrase>.'`` with [CLS]/[SEP], and where the phrase's pieces are."""
        caption = phrase.strip().lower().rstrip(".").strip() + "."
        enc = self._tok.encode(caption)
        ids = np.asarray(enc.ids, np.int64)
        if len(ids) > self.cfg.max_text_tokens:
            raise PerceptionError(
                f"prompt '{phrase}' is {len(ids)} tokens; "
                f"at most {self.cfg.max_text_tokens} are allowed"
            )
        if len(ids) < 3 or ids[0] != CLS_ID or ids[-1] != SEP_ID:
            raise ModelFileError(
                f"{self.vocab_path}: does not give [CLS]=101 / [SEP]=102; not bert-base-uncased"
            )
        pos = np.nonzero((ids != CLS_ID) & (ids != SEP_ID) & (ids != DOT_ID))[0]
        if len(pos) == 0:
            raise PerceptionError(f"prompt '{phrase}' has no words")
        return Tokens(ids=ids[None], phrase_positions=pos.astype(np.int64))

    def detect(
        self,
        frame: RgbdFrame,
        phrase: str,
        box_threshold: float,
        role: DetectionRole = "target",
    ) -> list[Detection]:
        del role  # a text detector reads the words
        tokens = self.tokenize(phrase)
        pixel_values = preprocess(frame.color, self.cfg)
        _, _, ph, pw = pixel_values.shape
        feeds = {
            "pixel_values": pixel_values,
            "input_ids": tokens.ids,
            "token_type_ids": np.zeros_like(tokens.ids),
            "attention_mask": np.ones_like(tokens.ids),
            "pixel_mask": np.ones((1, ph, pw), np.int64),
        }
        try:
            logits, boxes = self._sess.run(["logits", "pred_boxes"], feeds)
        except Exception as e:
            raise PerceptionError(
                f"Grounding DINO failed on '{phrase}': {str(e).splitlines()[0]}"
            ) from None
        return self.postprocess(
            logits, boxes, tokens, frame.width, frame.height, phrase, box_threshold
        )

    def postprocess(
        self,
        logits: NDArray[np.float32],
        boxes: NDArray[np.float32],
        tokens: Tokens,
        width: int,
        height: int,
        phrase: str,
        box_threshold: float,
    ) -> list[Detection]:
        """Sigmoid, phrase score = max over its tokens, both thresholds, boxes to pixel corners."""
        if (
            logits.ndim != 3
            or boxes.ndim != 3
            or boxes.shape[-1] != 4
            or logits.shape[1] != boxes.shape[1]
        ):
            raise PerceptionError(
                f"Grounding DINO outputs of shapes {logits.shape}, {boxes.shape} break the contract"
            )
        pos = tokens.phrase_positions[tokens.phrase_positions < logits.shape[2]]
        prob = 1.0 / (1.0 + np.exp(-logits[0].astype(np.float64)))
        score = prob[:, pos].max(axis=1)
        keep = (score >= box_threshold) & (score >= self.cfg.text_threshold)
        out: list[Detection] = []
        for q in np.nonzero(keep)[0]:
            cx, cy, bw, bh = (float(v) for v in boxes[0, q])
            x0 = np.clip((cx - bw / 2) * width, 0, width)
            x1 = np.clip((cx + bw / 2) * width, 0, width)
            y0 = np.clip((cy - bh / 2) * height, 0, height)
            y1 = np.clip((cy + bh / 2) * height, 0, height)
            if x1 - x0 < 1 or y1 - y0 < 1:
                continue
            out.append(
                Detection(
                    box_xyxy=(float(x0), float(y0), float(x1), float(y1)),
                    score=float(score[q]),
                    phrase=phrase,
                )
            )
        return sorted(out, key=lambda d: -d.score)
