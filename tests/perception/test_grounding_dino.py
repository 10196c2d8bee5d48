"""The Grounding DINO adapter, driven end to end through a tiny ONNX model of the same contract.

The model maps token ids to per-query logits through a lookup table (so the scores depend on
the real tokenizer's output), pads them to 256 text positions as the export does, and returns
fixed boxes; its pixel inputs are consumed, so their names and shapes must be right.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from perception.config import GroundingDinoConfig
from perception.grounding_dino import GroundingDinoDetector, preprocess, resized_size
from uvd.errors import ModelFileError
from uvd.frame import CameraIntrinsics, RgbdFrame

pytestmark = pytest.mark.fast

Q, T = 900, 256
WORDS = {"white": 2000, "table": 2001, "string": 2002, "access": 2003, "##ories": 2004}


def write_vocab(path: Path) -> None:
    vocab = [f"[unused{i}]" for i in range(2100)]
    vocab[0], vocab[100], vocab[101], vocab[102], vocab[103] = (
        "[PAD]",
        "[UNK]",
        "[CLS]",
        "[SEP]",
        "[MASK]",
    )
    vocab[1012] = "."
    for w, i in WORDS.items():
        vocab[i] = w
    path.write_text("\n".join(vocab) + "\n")


def logit_table() -> np.ndarray:
    t = np.full((2100, Q), -10.0, np.float32)
    t[WORDS["white"], 0], t[WORDS["table"], 0] = 3.0, 2.0  # q0: 0.95
    t[WORDS["table"], 1] = 0.0  # q1: 0.5, only through 'table'
    t[WORDS["white"], 2] = t[WORDS["table"], 2] = -0.8  # q2: 0.31, under the 0.35 box threshold
    t[WORDS["string"], 3] = 1.0  # q3: 0.73
    t[WORDS["access"], 4] = -1.3  # q4: 0.214: over 0.2 box threshold, under 0.25 text threshold
    t[WORDS["##ories"], 5] = 0.5  # q5: 0.62
    return t


BOXES = np.zeros((1, Q, 4), np.float32)
BOXES[0, :] = (0.5, 0.5, 0.1, 0.1)
BOXES[0, 0] = (0.5, 0.5, 0.5, 0.5)
BOXES[0, 1] = (0.25, 0.25, 0.5, 0.5)
BOXES[0, 3] = (0.9, 0.9, 0.4, 0.4)  # runs off the image: clipped


def write_model(path: Path) -> None:
    nodes = [
        helper.make_node("Gather", ["table", "input_ids"], ["g"], axis=0),  # (1, L, Q)
        helper.make_node("Transpose", ["g"], ["gt"], perm=[0, 2, 1]),  # (1, Q, L)
        helper.make_node("Shape", ["input_ids"], ["ids_shape"]),
        helper.make_node("Slice", ["ids_shape", "one", "two"], ["L"]),
        helper.make_node("Sub", ["T", "L"], ["padlen"]),
        helper.make_node("Concat", ["zeros5", "padlen"], ["pads"], axis=0),
        helper.make_node("Pad", ["gt", "pads", "padval"], ["padded"], mode="constant"),
        # consume the pixel and mask inputs: zero times their sums
        helper.make_node("ReduceSum", ["pixel_values"], ["ps"], keepdims=0),
        helper.make_node("Cast", ["pixel_mask"], ["pmf"], to=TensorProto.FLOAT),
        helper.make_node("ReduceSum", ["pmf"], ["pms"], keepdims=0),
        helper.make_node("Cast", ["attention_mask"], ["amf"], to=TensorProto.FLOAT),
        helper.make_node("Cast", ["token_type_ids"], ["ttf"], to=TensorProto.FLOAT),
        helper.make_node("ReduceSum", ["amf"], ["ams"], keepdims=0),
        helper.make_node("ReduceSum", ["ttf"], ["tts"], keepdims=0),
        helper.make_node("Sum", ["ps", "pms", "ams", "tts"], ["all"]),
        helper.make_node("Mul", ["all", "zero"], ["nothing"]),
        helper.make_node("Add", ["padded", "nothing"], ["logits"]),
        helper.make_node("Add", ["boxes", "nothing"], ["pred_boxes"]),
    ]
    inits = [
        numpy_helper.from_array(logit_table(), "table"),
        numpy_helper.from_array(np.array([1], np.int64), "one"),
        numpy_helper.from_array(np.array([2], np.int64), "two"),
        numpy_helper.from_array(np.array([T], np.int64), "T"),
        numpy_helper.from_array(np.zeros(5, np.int64), "zeros5"),
        numpy_helper.from_array(np.array(-20.0, np.float32), "padval"),
        numpy_helper.from_array(np.array(0.0, np.float32), "zero"),
        numpy_helper.from_array(BOXES, "boxes"),
    ]
    i64 = TensorProto.INT64
    graph = helper.make_graph(
        nodes,
        "tiny_grounding_dino",
        [
            helper.make_tensor_value_info("pixel_values", TensorProto.FLOAT, [1, 3, "H", "W"]),
            helper.make_tensor_value_info("input_ids", i64, [1, "L"]),
            helper.make_tensor_value_info("token_type_ids", i64, [1, "L"]),
            helper.make_tensor_value_info("attention_mask", i64, [1, "L"]),
            helper.make_tensor_value_info("pixel_mask", i64, [1, "H", "W"]),
        ],
        [
            helper.make_tensor_value_info("logits", TensorProto.FLOAT, [1, Q, T]),
            helper.make_tensor_value_info("pred_boxes", TensorProto.FLOAT, [1, Q, 4]),
        ],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.checker.check_model(model)
    onnx.save(model, str(path))


@pytest.fixture(scope="module")
def detector(tmp_path_factory) -> GroundingDinoDetector:
    d = tmp_path_factory.mktemp("gd")
    write_vocab(d / "vocab.txt")
    write_model(d / "model.onnx")
    return GroundingDinoDetector(GroundingDinoConfig(), d / "model.onnx", d / "vocab.txt")


@pytest.fixture(scope="module")
def frame() -> RgbdFrame:
    rng = np.random.default_rng(0)
    return RgbdFrame(
        rng.integers(0, 255, (480, 640, 3), dtype=np.uint8),
        np.ones((480, 640), np.float32),
        CameraIntrinsics(500, 500, 320, 240, 640, 480),
    )


def test_tokens_are_wordpiece_with_cls_sep_and_dot(detector: GroundingDinoDetector) -> None:
    t = detector.tokenize("White Table")
    assert t.ids.tolist() == [[101, 2000, 2001, 1012, 102]]
    assert t.phrase_positions.tolist() == [1, 2]
    t = detector.tokenize("accessories")
    assert t.ids.tolist() == [[101, 2003, 2004, 1012, 102]]


def test_target_pass_scores_boxes_and_thresholds(
    detector: GroundingDinoDetector, frame: RgbdFrame
) -> None:
    dets = detector.detect(frame, "white table", 0.35)
    assert [round(d.score, 3) for d in dets] == [round(1 / (1 + np.exp(-3.0)), 3), 0.5]
    assert dets[0].box_xyxy == pytest.approx((160.0, 120.0, 480.0, 360.0))
    assert dets[1].box_xyxy == pytest.approx((0.0, 0.0, 320.0, 240.0))
    assert all(d.phrase == "white table" for d in dets)


def test_fine_phrases_one_per_pass_with_text_threshold(
    detector: GroundingDinoDetector, frame: RgbdFrame
) -> None:
    s = detector.detect(frame, "string", 0.2)
    assert len(s) == 1 and s[0].score == pytest.approx(1 / (1 + np.exp(-1.0)))
    assert s[0].box_xyxy == pytest.approx((448.0, 336.0, 640.0, 480.0))  # clipped at the border
    a = detector.detect(frame, "accessories", 0.2)  # q4 fails the 0.25 text threshold
    assert len(a) == 1 and a[0].score == pytest.approx(1 / (1 + np.exp(-0.5)))


def test_preprocessing_resize_and_normalisation() -> None:
    cfg = GroundingDinoConfig()
    assert resized_size(480, 640, cfg) == (800, 1067)
    assert resized_size(100, 1000, cfg) == (133, 1333)
    assert resized_size(480, 640, GroundingDinoConfig(fixed_size_hw=(800, 800))) == (800, 800)
    img = np.empty((48, 64, 3), np.uint8)
    img[:] = (124, 116, 104)  # about the ImageNet mean
    x = preprocess(img, cfg)
    assert x.shape == (1, 3, 800, 1067) and x.dtype == np.float32
    expect = (np.array([124, 116, 104]) / 255 - [0.485, 0.456, 0.406]) / [0.229, 0.224, 0.225]
    assert np.allclose(x[0, :, 400, 500], expect, atol=1e-5)


def test_missing_files_say_what_to_obtain(tmp_path: Path) -> None:
    with pytest.raises(ModelFileError, match="Grounding DINO model missing.*geometric"):
        GroundingDinoDetector(GroundingDinoConfig(), tmp_path / "m.onnx", tmp_path / "v.txt")
    (tmp_path / "m.onnx").write_bytes(b"not onnx")
    write_vocab(tmp_path / "v.txt")
    with pytest.raises(ModelFileError, match="not a loadable ONNX model"):
        GroundingDinoDetector(GroundingDinoConfig(), tmp_path / "m.onnx", tmp_path / "v.txt")
