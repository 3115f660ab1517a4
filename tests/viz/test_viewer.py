"""The exported viewer page, read back without a browser: the embedded viser recording (zstd + msgpack, the
timeline as JSON with base64 typed arrays) holds every frame's values; atomic writing; errors; ``mamihoi view``."""

from __future__ import annotations

import base64
import json
import re
import sys

import numpy as np
import pytest

pytest.importorskip("viser4d", reason="the viewer extra (pip install 'mamihoi[viewer]') is not installed")

from mamihoi.viz.viewer import HOIViewer, require_viser  # noqa: E402

_RECORDING = "window.__VISER4D__.loadRecording("


def _typed(value):
    """Decode viser4d's ``{"__typed_array": dtype, "base64": ...}`` leaves into numpy arrays."""
    if isinstance(value, dict) and "__typed_array" in value:
        return np.frombuffer(base64.b64decode(value["base64"]), dtype=np.dtype(value["__typed_array"]))
    if isinstance(value, dict):
        return {k: _typed(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_typed(v) for v in value]
    return value


def read_page(html: str) -> tuple[list[dict], list[dict[str, dict]]]:
    """``(static messages, per-step scene)`` of an exported page: the scene of step t maps each timeline node
    to its properties at t (creation props, then ``position`` / ``wxyz`` / updated props folded in order)."""
    import msgspec
    import zstandard

    data = base64.b64decode(re.search(r'window.__VISER_EMBED_DATA__="([^"]+)"', html).group(1))
    inner = zstandard.ZstdDecompressor().decompress(data[8:], max_output_size=int.from_bytes(data[:8], "little"))
    length = int.from_bytes(inner[:8], "little")
    messages = [m for _, m in msgspec.msgpack.decode(inner[8:8 + length])["messages"]]
    source = next(m["source"] for m in messages if m["type"] == "RunJavascriptMessage"
                  and m["source"].startswith(_RECORDING))
    recording = json.loads(json.loads(source[len(_RECORDING):source.rindex(")")]))
    state: dict[str, dict] = {}
    steps = []
    for delta in recording["block"]["deltas"]:
        for name in delta["deleteNodes"]:
            state.pop(name, None)
        for put in delta["puts"]:
            message = _typed(put["message"])
            node = state.setdefault(put["name"], {})
            if "props" in message:
                node.update(message["props"], kind=message["type"])
            elif "updates" in message:
                node.update(message["updates"])
            elif message.get("type") == "SetPositionMessage":
                node["position"] = np.asarray(message["position"])
            elif message.get("type") == "SetOrientationMessage":
                node["wxyz"] = np.asarray(message["wxyz"])
        steps.append({name: dict(props) for name, props in state.items()})
    assert recording["numSteps"] == len(steps)
    return messages, steps


@pytest.fixture(scope="module")
def page(tmp_path_factory, make_result):
    result = make_result()
    path = HOIViewer(result).export_html(tmp_path_factory.mktemp("page") / "view.html")
    return result, path, read_page(path.read_text())


def test_page_holds_every_frame(page) -> None:
    result, path, (messages, steps) = page
    assert len(steps) == result.frames
    for t in (0, 7, result.frames - 1):
        scene = steps[t]
        points = scene["/sample/body/bones"]["points"].reshape(-1, 2, 3)
        assert np.array_equal(points[:, 1], result.sample.joints[t, 1:])
        assert np.array_equal(scene["/ground_truth/body/joints"]["points"].reshape(-1, 3),
                              result.ground_truth.joints[t])
        assert np.allclose(scene["/sample/object"]["position"], result.sample.obj_com[t], atol=1e-6)
    assert steps[0]["/sample/body/contacts"]["colors"].reshape(4, 3)[0].tolist() == [140, 140, 140]
    assert steps[-1]["/sample/body/contacts"]["colors"].reshape(4, 3)[0].tolist() == [26, 191, 51]
    kinds = {m["type"] for m in messages}
    assert {"GridMessage", "LabelMessage", "SetCameraPositionMessage"} <= kinds
    assert "document.title" in messages[-1]["source"] and "?frame" not in messages[-1]["source"]
    assert sorted(p.name for p in path.parent.iterdir()) == ["view.html"]  # no temp file left


def test_export_is_atomic_and_checks_the_suffix(tmp_path, result, monkeypatch) -> None:
    viewer = HOIViewer(result)
    with pytest.raises(ValueError, match=r"should end in \.html"):
        viewer.export_html(tmp_path / "view.png")

    def broken(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(HOIViewer, "html", broken)
    with pytest.raises(KeyboardInterrupt):
        viewer.export_html(tmp_path / "view.html")
    assert list(tmp_path.iterdir()) == []


def test_missing_viser_names_the_extra(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "viser4d", None)
    with pytest.raises(ImportError, match=r"pip install 'mamihoi\[viewer\]'"):
        require_viser()


def test_mamihoi_view_cli(tmp_path, result, capsys) -> None:
    from mamihoi.cli import main
    from mamihoi.viz.export import write_npz

    s, g = result.sample, result.ground_truth
    write_npz(tmp_path / "res" / "seq.npz", {
        "seq_name": np.array("seq"), "global_jpos": s.joints, "obj_com": s.obj_com, "obj_rot": s.obj_rot,
        "contacts": s.contacts, "gt_global_jpos": g.joints, "gt_obj_com": g.obj_com, "gt_obj_rot": g.obj_rot})
    write_npz(tmp_path / "res" / "said.npz", {
        "seq_name": np.array("said"), "global_jpos": s.joints[:5], "obj_com": s.obj_com[:5], "obj_rot": s.obj_rot[:5],
        "text": np.array("push the box"), "sampler": np.array('{"sampler": "dpmpp", "steps": 20, "seed": 3}')})
    assert main(["view", str(tmp_path / "res"), "--list"]) == 0
    assert capsys.readouterr().out.splitlines() == [  # what each file says; "-" where it does not
        "name  frames  seed  sampler   text",
        "said  5       3     dpmpp 20  push the box",
        "seq   24      -     -         -"]
    assert main(["view", str(tmp_path / "res"), "--export", str(tmp_path / "out.html")]) == 0
    assert "wrote" in capsys.readouterr().out
    _, steps = read_page((tmp_path / "out.html").read_text())
    assert steps[3]["/sample/object"]["kind"] == "FrameMessage"  # no mesh anywhere: an axes frame
    assert main(["view", str(tmp_path / "missing")]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_live_server_serves_the_client_and_the_timeline(result) -> None:
    import urllib.request

    server = HOIViewer(result).serve(port=0, block=False)
    try:
        assert server.num_steps == result.frames and server.fps == result.fps
        with urllib.request.urlopen(f"http://127.0.0.1:{server.get_port()}/", timeout=30) as reply:
            assert reply.status == 200 and b"<html" in reply.read().lower()
    finally:
        server.stop()
