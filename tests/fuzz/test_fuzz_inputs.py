"""Every file uvd reads, fuzzed in process: the reader either returns a valid value or raises
one of uvd's own errors with a one-line message naming the file (the CLI turns it into
``uvd: error: ...``, exit 2). Anything else (a traceback) fails the property."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from uvd.errors import UvdError

pytestmark = pytest.mark.fast

PCD = Path(__file__).resolve().parents[1] / "data" / "pcl" / "table_scene_mug_stereo_textured.pcd"


def user_error(e: BaseException, where: Path) -> None:
    assert isinstance(e, UvdError) and e.exit_code == 2, f"{type(e).__name__}: {e}"
    msg = str(e)
    assert "\n" not in msg and str(where) in msg, msg


# --- PCD files ------------------------------------------------------------------------------

HEADER = b"# .PCD v0.7\nVERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"


@st.composite
def pcd_bytes(draw: st.DrawFn) -> bytes:
    kind = draw(st.sampled_from(["random", "header", "mutated"]))
    if kind == "random":
        return draw(st.binary(max_size=2048))
    if kind == "header":
        w = draw(st.sampled_from([b"0", b"-3", b"4", b"x", b"99999999999"]))
        h = draw(st.sampled_from([b"0", b"1", b"2", b"nan"]))
        data = draw(st.sampled_from([b"ascii", b"binary", b"binary_compressed", b"zip"]))
        body = draw(st.binary(max_size=512))
        dims = b"WIDTH " + w + b"\nHEIGHT " + h + b"\nPOINTS 8\n"
        return HEADER + dims + b"DATA " + data + b"\n" + body
    raw = PCD.read_bytes()[:4096]
    cut = draw(st.integers(0, len(raw)))
    flip = draw(st.binary(min_size=1, max_size=16))
    return raw[:cut] + flip + raw[cut + len(flip) :]


@settings(max_examples=80)
@given(data=pcd_bytes())
def test_pcd_reader_never_raises_anything_but_a_frame_error(
    tmp_path_factory: Any, data: bytes
) -> None:
    from drivers.frame_files import load_frame

    p = tmp_path_factory.mktemp("pcd") / "f.pcd"
    p.write_bytes(data)
    try:
        frame = load_frame(str(p))
    except Exception as e:  # noqa: BLE001  # the property: only uvd's own errors
        user_error(e, p)
    else:
        assert frame.depth.shape == frame.color.shape[:2]


# --- frame folders --------------------------------------------------------------------------

json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(10**12), 10**12)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8),
    lambda inner: (
        st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=6), inner, max_size=5)
    ),
    max_leaves=12,
)
intrinsics = st.fixed_dictionaries(
    {},
    optional={
        k: json_values | st.floats(-1000, 1000)
        for k in ("fx", "fy", "cx", "cy", "depth_scale", "T_base_camera", "extra")
    },
)


@settings(max_examples=60)
@given(
    intr=st.one_of(intrinsics, json_values),
    color=st.sampled_from(["good", "junk", "missing", "size"]),
    depth=st.sampled_from(["good", "junk", "missing", "8bit"]),
)
def test_frame_folder_reader_never_raises_anything_but_a_frame_error(
    tmp_path_factory: Any, intr: Any, color: str, depth: str
) -> None:
    import cv2

    from drivers.frame_files import load_frame

    d = tmp_path_factory.mktemp("frame")
    (d / "intrinsics.json").write_text(json.dumps(intr))
    if color != "missing":
        img = np.zeros((12 if color == "size" else 10, 8, 3), np.uint8)
        if color == "junk":
            (d / "color.png").write_bytes(b"\x89PNG junk")
        else:
            cv2.imwrite(str(d / "color.png"), img)
    if depth != "missing":
        if depth == "junk":
            (d / "depth.png").write_bytes(b"not a png")
        else:
            dep = np.full((10, 8), 1000 if depth == "good" else 200, np.uint16)
            dep = dep if depth == "good" else dep.astype(np.uint8)
            cv2.imwrite(str(d / "depth.png"), dep)
    try:
        load_frame(str(d))
    except Exception as e:  # noqa: BLE001  # the property: only uvd's own errors
        assert isinstance(e, UvdError) and e.exit_code == 2, f"{type(e).__name__}: {e}"
        assert "\n" not in str(e) and str(d) in str(e), str(e)


# --- points CSV -----------------------------------------------------------------------------

cells = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["", " ", "1e999", "-0", "0x10", "nan", "inf", "1,2", "é", "\x00"]),
    st.text(max_size=6),
)
csv_text = st.one_of(
    st.text(max_size=300),
    st.lists(st.lists(cells, min_size=0, max_size=8), max_size=8).map(
        lambda rows: "x,y,z,nx,ny,nz\n" + "\n".join(",".join(r) for r in rows)
    ),
)


@settings(max_examples=150)
@given(text=csv_text, binary=st.binary(max_size=64), as_bytes=st.booleans())
def test_points_csv_reader(tmp_path_factory: Any, text: str, binary: bytes, as_bytes: bool) -> None:
    from app.plan_cmd import read_points_csv

    p = tmp_path_factory.mktemp("csv") / "p.csv"
    if as_bytes:
        p.write_bytes(text.encode("utf-8", "surrogatepass") + binary)
    else:
        p.write_text(text, encoding="utf-8", errors="surrogatepass")
    try:
        pts, nrm = read_points_csv(p)
    except Exception as e:  # noqa: BLE001  # the property: only uvd's own errors
        user_error(e, p)
    else:
        assert np.isfinite(pts).all() and np.allclose(np.linalg.norm(nrm, axis=1), 1.0)


# --- config ---------------------------------------------------------------------------------


def _known_keys() -> list[tuple[str, ...]]:
    from app.config import DEFAULT_CONFIG

    out: list[tuple[str, ...]] = []

    def walk(d: Any, path: tuple[str, ...]) -> None:
        if isinstance(d, dict):
            for k, v in d.items():
                out.append((*path, str(k)))
                walk(v, (*path, str(k)))

    walk(yaml.safe_load(Path(DEFAULT_CONFIG).read_text()), ())
    return out


KEYS = _known_keys()
yaml_values = st.one_of(
    json_values,
    st.lists(st.floats(-10, 10), min_size=0, max_size=17),
    st.sampled_from([-1, 0, 1, 0.5, 1e9, "null", "tsp", "file", "peer", True]),
)


@st.composite
def config_tree(draw: st.DrawFn) -> Any:
    tree: dict[str, Any] = {}
    for _ in range(draw(st.integers(0, 6))):
        key = list(draw(st.sampled_from(KEYS)))
        if draw(st.integers(0, 9)) == 0:
            key[-1] = draw(st.text(min_size=1, max_size=6))
        node = tree
        for k in key[:-1]:
            nxt = node.setdefault(k, {})
            if not isinstance(nxt, dict):
                break
            node = nxt
        else:
            node[key[-1]] = draw(yaml_values)
    return tree


@settings(max_examples=150)
@given(
    tree=st.one_of(config_tree(), json_values),
    junk=st.sampled_from(["", "\t:", "[", "!!python/object:os.system {}"]),
)
def test_config_loader(tmp_path_factory: Any, tree: Any, junk: str) -> None:
    from app.config import load_config

    p = tmp_path_factory.mktemp("cfg") / "c.yaml"
    p.write_text(yaml.safe_dump(tree) + junk)
    try:
        cfg = load_config(str(p))
    except Exception as e:  # noqa: BLE001  # the property: only uvd's own errors
        user_error(e, p)
    else:  # a config that loads holds no NaN or infinity anywhere
        from app.config import _non_finite, config_as_dict

        assert _non_finite(config_as_dict(cfg)) is None


# --- resume folders -------------------------------------------------------------------------

run_records = st.one_of(
    json_values,
    st.fixed_dictionaries(
        {},
        optional={
            k: json_values | st.sampled_from(["dry", "real", "FAULT", 1, 1.5, -1])
            for k in ("run_id", "mode", "outcome", "started", "attempts", "inject", "history")
        },
    ),
)
progress_records = st.one_of(
    json_values,
    st.fixed_dictionaries(
        {},
        optional={
            "done": st.lists(st.integers(-3, 10**20), max_size=5) | json_values,
            "unreachable": st.dictionaries(st.text(max_size=4), json_values, max_size=3),
            "last_q": st.lists(st.floats(allow_nan=True), max_size=7) | json_values,
            "t_reached_s": json_values,
            "points": json_values,
            "plan_attempts": json_values,
        },
    ),
)


@settings(max_examples=150)
@given(run=run_records, prog=progress_records, raw=st.binary(max_size=40), use_raw=st.booleans())
def test_resume_folder_readers(
    tmp_path_factory: Any, run: Any, prog: Any, raw: bytes, use_raw: bool
) -> None:
    from app.readback import read_progress, read_run_record

    d = tmp_path_factory.mktemp("run")
    (d / "run.json").write_bytes(raw if use_raw else json.dumps(run).encode())
    (d / "progress.json").write_text(json.dumps(prog))
    for name, reader in (("run.json", read_run_record), ("progress.json", read_progress)):
        try:
            rec = reader(d / name)
        except Exception as e:  # noqa: BLE001  # the property: only uvd's own errors
            user_error(e, d / name)
        else:
            if name == "progress.json":
                assert rec.last_q is None or np.isfinite(rec.last_q).all()


# --- the simulator's RTDE recipes, in process (the parser) ----------------------------------


@settings(max_examples=100)
@given(
    names=st.lists(
        st.text(max_size=30) | st.sampled_from(["timestamp", "actual_q", "NOT_A_VAR"]),
        max_size=6,
    )
)
def test_rtde_type_lookup_is_total(names: list[str]) -> None:
    from drivers.ursim.rtde_types import input_type, output_type

    for n in names:
        for f in (input_type, output_type):
            t = f(n)
            assert t is None or isinstance(t, str)
