"""Interactive 3D viewer of a result, on viser + viser4d: the body (skeleton, or the SMPL-X mesh when a model
folder is given), the object mesh posed per frame, waypoints, contacts highlighted, the ground truth beside the
sample, and a timeline (play, pause, step, scrub, speed, loop) drawn by viser4d's playback bar.

- :meth:`HOIViewer.serve`: a live server for a browser (``http://localhost:8080``).
- :meth:`HOIViewer.export_html`: one self-contained HTML file (viser's client bundle, the scene and the recorded
  timeline inlined; nothing is fetched at load, so it opens offline). ``page.html?frame=40`` opens it paused at
  frame 40.
- ``mamihoi view PATH [--port N] [--export out.html]`` (:func:`main`).

viser is an optional dependency: ``pip install mamihoi[viewer]``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mamihoi._io import atomic_write
from mamihoi.viz.viewer_data import (ViewerResult, describe_result, list_results, load_result, result_from_arrays,
                                     result_from_motion)
from mamihoi.viz.viewer_scene import SceneNode, build_scene, camera_pose, ground_truth_offset

__all__ = ["HOIViewer", "main", "load_result", "result_from_arrays", "result_from_motion", "require_viser"]

_FOV = np.deg2rad(50.0)
_AMBIENT = 1.0  # fill light beside viser's two directional lights (in place of its environment map)
# Runs in the page after the recording is loaded: ``?frame=N`` pauses playback at frame N. It reaches into the
# viser4d runtime's player (pinned by the viewer extra; tests/viz/test_viewer_browser.py drives it).
_URL_FRAME = """(() => {
  const frame = new URLSearchParams(window.location.search).get("frame");
  const player = window.__VISER4D__ && window.__VISER4D__.controller && window.__VISER4D__.controller.player;
  if (frame !== null && player) { player.pause(); player.seek(Math.max(0, parseInt(frame, 10) || 0)); }
})();"""
# First in the page's <head>, for headless browsers only. The "Software WebGL rendering detected" notice is hidden
# (a headless browser always renders in software; the notice covers the corner). And with ``?frame=N``: everything
# the page draws waits for animation frames (the recording is applied in the render loop, which runs on demand),
# and headless chromium with --virtual-time-budget runs the page's timers through the budget in a fraction of a
# real second with few or no animation frames, so its screenshot showed the floor alone. Until frame N is applied
# and 12 more frames are drawn, every animation frame is therefore also requested from a timer (whichever comes
# first runs), which virtual time does run; then animation frames are the browser's own again (each frame costs
# real time in software rendering: no more of them than needed). Reaches into the viser4d runtime and the viser
# client (both pinned by the viewer extra; tests/viz/test_viewer_browser.py takes the plain screenshot).
_HEADLESS = """(() => {
  if (!/Headless/.test(navigator.userAgent) && !navigator.webdriver) return;
  document.head.appendChild(document.createElement("style")).textContent =
    "#webgl-software-rendering { display: none !important; }";
  const frame = new URLSearchParams(window.location.search).get("frame");
  if (frame === null) return;
  const wanted = Math.max(0, parseInt(frame, 10) || 0);
  const applied = () => {
    const runtime = window.__VISER4D__;
    const debug = runtime && runtime.debug;
    const viewer = runtime && runtime.viser && runtime.viser.viewer;
    return !!(debug && viewer) && !debug.playing && debug.appliedStep === Math.min(wanted, debug.numSteps - 1)
      && viewer.mutable.current.messageQueue.length === 0;
  };
  const nativeRequest = window.requestAnimationFrame.bind(window);
  const nativeCancel = window.cancelAnimationFrame.bind(window);
  const pending = new Map();
  let next = 1, settle = 12;
  const cancel = (id) => {
    const entry = pending.get(id);
    if (entry) { pending.delete(id); nativeCancel(entry.frame); clearTimeout(entry.timer); }
    return entry;
  };
  window.requestAnimationFrame = (callback) => {
    const id = -next++;
    const run = () => {
      if (!cancel(id)) return;
      if (applied() && --settle <= 0) window.requestAnimationFrame = nativeRequest;
      callback(performance.now());
    };
    pending.set(id, { frame: nativeRequest(run), timer: setTimeout(run, 16) });
    return id;
  };
  window.cancelAnimationFrame = (id) => { if (!cancel(id)) nativeCancel(id); };
})();"""


def require_viser():
    """Import viser and viser4d, or fail with the extra to install."""
    try:
        import viser
        import viser4d
    except ImportError as error:
        raise ImportError(f"the viewer needs viser and viser4d ({error.name} is missing): "
                          "pip install 'mamihoi[viewer]'") from None
    return viser, viser4d


class HOIViewer:
    """A result and the scene built from it.

    Args:
        result: what to show (:func:`load_result`, :func:`result_from_motion`).
        body_model_folder: SMPL-X model folder (``smplx/SMPLX_NEUTRAL.npz``): draw body meshes instead of
            skeletons (neutral mean shape, see :mod:`mamihoi.viz.body_mesh`).
        gt_offset: ``[3]`` metres between the sample and the ground truth (default: beside it along y).
    """

    def __init__(self, result: ViewerResult, *, body_model_folder: str | os.PathLike | None = None,
                 gt_offset: Sequence[float] | None = None) -> None:
        self.result = result
        self.gt_offset = ground_truth_offset(result) if gt_offset is None else np.asarray(gt_offset, np.float32)
        meshes = {}
        if body_model_folder is not None:
            from mamihoi.viz.body_mesh import smplx_mesh_frames

            for group, motion in (("/sample", result.sample), ("/ground_truth", result.ground_truth)):
                if motion is None:
                    continue
                if motion.joint_rot is None:
                    raise ValueError(f"HOIViewer: the SMPL-X mesh of {group[1:]} needs its joint rotations "
                                     "(joint_rot); export them or leave body_model_folder None")
                meshes[group] = smplx_mesh_frames(motion.joint_rot, motion.joints[:, 0], body_model_folder)
        self.nodes: list[SceneNode] = build_scene(result, body_meshes=meshes, gt_offset=self.gt_offset)

    @classmethod
    def from_path(cls, path: str | os.PathLike, *, sequence: str | None = None, mesh: Any = None,
                  data_root: str | os.PathLike | None = None, **kwargs: Any) -> HOIViewer:
        """Load ``path`` (an ``.npz`` or a results folder) with :func:`load_result` and build its viewer."""
        return cls(load_result(path, sequence=sequence, mesh=mesh, data_root=data_root), **kwargs)

    @property
    def frames(self) -> int:
        return self.result.frames

    def record(self, server: Any) -> Any:
        """Add the scene to a ``viser4d.Viser4dServer`` of :attr:`frames` steps: static nodes once, the others
        created at step 0 and updated on every step where a property changes. Returns the server."""
        if server.num_steps != self.frames:
            raise ValueError(f"HOIViewer.record: the server has {server.num_steps} steps, the result "
                             f"{self.frames} frames")
        server.scene.set_up_direction("+z")
        # No environment map: viser's default one is an HDR image the browser decodes in the background, and until
        # it is decoded the whole 3D canvas is drawn at 5 % opacity, fading in after; a screenshot taken meanwhile
        # (headless chromium's --virtual-time-budget) shows the scene faded to white. An ambient light fills instead.
        server.scene.configure_environment_map(hdri=None)
        server.scene.add_light_ambient("/fill_light", intensity=_AMBIENT)
        position, look_at = camera_pose(self.result, self.gt_offset, _FOV)
        server.initial_camera.fov = float(_FOV)
        server.initial_camera.position = tuple(float(x) for x in position)
        server.initial_camera.look_at = tuple(float(x) for x in look_at)
        for node in self.nodes:
            if not node.timeline:
                getattr(server.scene, f"add_{node.kind}")(node.name, **node.create)
        animated = [node for node in self.nodes if node.timeline]
        handles: list[Any] = []
        with server.at(0) as step:
            for node in animated:
                handles.append(getattr(step.scene, f"add_{node.kind}")(node.name, **node.create))
        for t in range(1, self.frames):
            with server.at(t):
                for node, handle in zip(animated, handles):
                    for prop, values in node.frames.items():
                        if not np.array_equal(values[t], values[t - 1]):
                            setattr(handle, prop, values[t])
        return server

    def _server(self, *, host: str, port: int, speed: float = 1.0, verbose: bool = True) -> Any:
        _, viser4d = require_viser()
        server = viser4d.Viser4dServer(num_steps=self.frames, fps=float(self.result.fps), loop=True,
                                       playback_speed=speed, host=host, port=port, verbose=verbose)
        try:
            return self.record(server)
        except BaseException:
            server.stop()
            raise

    def _title(self) -> str:
        return " - ".join(x for x in (self.result.name, self.result.text) if x) or "mamihoi result"

    def html(self, *, dark_mode: bool = False) -> str:
        """The self-contained page (a string); see :meth:`export_html`."""
        import contextlib
        import io

        from viser4d import _viser as bridge

        # a throw-away server on a free local port; viser prints its address banner even when not verbose
        with contextlib.redirect_stdout(io.StringIO()):
            server = self._server(host="127.0.0.1", port=0, verbose=False)
            try:
                serializer = server._export_serializer(0, None)
                script = f"document.title = {json.dumps(self._title())};\n{_URL_FRAME}"
                bridge.append_serializer_message(serializer,
                                                 bridge.run_javascript_message(script).as_serializable_dict())
                page = serializer.as_html(dark_mode=dark_mode)
            finally:
                server.stop()
        if "<head>" not in page:
            raise RuntimeError("HOIViewer.html: viser's page has no <head> (another viser version?); the viewer "
                               "extra pins viser>=1.1.1,<1.2")
        return page.replace("<head>", f"<head>\n    <script>{_HEADLESS}</script>", 1)

    def export_html(self, path: str | os.PathLike, *, dark_mode: bool = False) -> Path:
        """Write the page to ``path`` atomically: a single HTML file holding viser's client, the scene and the
        timeline, which opens offline in a browser (file://). ``?frame=N`` in its URL opens it paused at N."""
        path = Path(path)
        if path.suffix.lower() not in (".html", ".htm"):
            raise ValueError(f"export_html: {path} should end in .html")
        return atomic_write(path, self.html(dark_mode=dark_mode))

    def serve(self, *, host: str = "127.0.0.1", port: int = 8080, speed: float = 1.0, block: bool = True) -> Any:
        """Start a live viser server showing the result (a free port at or after ``port``). With ``block`` it
        serves until Ctrl-C; otherwise it returns the running ``Viser4dServer`` (call ``.stop()``)."""
        server = self._server(host=host, port=port, speed=speed)
        server.gui.add_markdown(f"**{self.result.name or 'result'}**\n\n{self.result.text}")
        if not block:
            return server
        try:
            server.sleep_forever()
        except KeyboardInterrupt:
            pass
        finally:
            server.stop()
        return server


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mamihoi view", description="View a result (an .npz written by "
                                     "`mamihoi predict`, or a folder of them, e.g. a `mamihoi generate --out` "
                                     "folder) in the browser, or export it as one offline HTML page.")
    parser.add_argument("path", type=Path, help="an .npz result or a results folder")
    parser.add_argument("--sequence", help="which result of a folder (file stem; default: the first)")
    parser.add_argument("--list", action="store_true", help="list the results of a folder (name, frames, seed, "
                        "sampler and steps, prompt) and exit")
    parser.add_argument("--export", type=Path, metavar="OUT.html", help="write a self-contained HTML page "
                        "instead of serving")
    parser.add_argument("--host", default="127.0.0.1", help="live server address (0.0.0.0: reachable from "
                        "other machines)")
    parser.add_argument("--port", type=int, default=8080, help="live server port (the next free one is used if "
                        "taken)")
    parser.add_argument("--speed", type=float, default=1.0, help="initial playback speed")
    parser.add_argument("--mesh", help="object mesh file in the object's rest frame (default: the _ply folder "
                        "beside the result, or --data-root)")
    parser.add_argument("--data-root", help="dataset folder holding captured_objects/ (object meshes by name)")
    parser.add_argument("--body-model-folder", help="SMPL-X model folder (smplx/SMPLX_NEUTRAL.npz): draw body "
                        "meshes instead of skeletons")
    return parser


def _listing(folder: Path) -> str:
    """``mamihoi view --list``: one row per result, ``name  frames  seed  sampler  text`` (``-`` where unknown)."""
    rows = [describe_result(f) for f in list_results(folder)]
    if not rows:
        raise FileNotFoundError(f"{folder} holds no .npz result; give a folder written by `mamihoi generate` or "
                                "`mamihoi predict`")

    def cell(value: Any) -> str:
        return "-" if value is None or value == "" else str(value)

    table = [("name", "frames", "seed", "sampler", "text")] + [
        (r["name"], cell(r["frames"]), cell(r["seed"]),
         "-" if r["sampler"] is None else f"{r['sampler']} {cell(r['steps'])}", cell(r["text"])) for r in rows]
    widths = [max(len(row[i]) for row in table) for i in range(4)]
    return "".join("  ".join(c.ljust(w) for c, w in zip(row[:4], widths)) + f"  {row[4]}\n" for row in table)


def main(argv: Sequence[str] | None = None) -> int:
    """``mamihoi view``: returns the exit code."""
    args = _parser().parse_args(argv)
    try:
        if args.list:
            if not args.path.is_dir():
                raise FileNotFoundError(f"--list needs a results folder; {args.path} is not one")
            sys.stdout.write(_listing(args.path))
            return 0
        require_viser()
        viewer = HOIViewer.from_path(args.path, sequence=args.sequence, mesh=args.mesh, data_root=args.data_root,
                                     body_model_folder=args.body_model_folder)
        if args.export is not None:
            out = viewer.export_html(args.export)
            sys.stdout.write(f"wrote {out} ({out.stat().st_size / 1e6:.1f} MB, {viewer.frames} frames)\n")
            return 0
        viewer.serve(host=args.host, port=args.port, speed=args.speed)
    except (FileNotFoundError, ImportError, ValueError, KeyError) as error:
        sys.stderr.write(f"mamihoi view: {error}\n")
        return 2
    return 0
