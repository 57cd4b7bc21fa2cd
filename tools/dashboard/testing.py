"""Helpers shared by the dashboard tests and benchmark: a real SIL log, a served dashboard, and a
websocket client that speaks viser's wire protocol (version-pinned: viser>=1.1,<1.2).

Wire format (viser 1.1 `infra._infra._message_producer`): each websocket frame is
``[u64 msgpack size][u64 zstd size][zstd(msgpack {"messages": [...], "binaryBufferLengths": [...]})]``
followed by the binary buffers (8-byte aligned) that ``{"__binary_index": i, "dtype": d}``
placeholders refer to. Client -> server messages are plain msgpack dicts with a ``type``.
"""

from __future__ import annotations

import asyncio
import os
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np

from geol1.tools.dashboard.live import free_port, geol1_cmd  # noqa: F401  (re-exported)


def sil_log(
    out_dir: Path, *, duration: float = 3.0, scenario: str | None = None, timeout: float = 240.0
) -> Path:
    """Run a short real ``geol1 sil`` (in-process bus, lockstep, headless) once; return its run
    directory (one ``<process>.mcap`` per process, ``summary.json``).

    Cached: a second call with the same directory reuses the run.
    """
    out_dir = Path(out_dir)
    if (out_dir / "summary.json").exists() and sorted(out_dir.glob("*.mcap")):
        return out_dir
    out_dir.mkdir(parents=True, exist_ok=True)
    cmd = [
        *geol1_cmd(),
        "sil",
        "--bus",
        "inproc",
        "--lockstep",
        "--headless",
        "--duration",
        str(duration),
        "--out",
        str(out_dir),
    ]
    if scenario:
        cmd += ["--scenario", scenario]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    logs = sorted(out_dir.glob("*.mcap"))
    if r.returncode != 0 or not logs:
        raise RuntimeError(
            f"{' '.join(cmd)} failed ({r.returncode}):\n{r.stdout[-2000:]}\n{r.stderr[-3000:]}"
        )
    return out_dir


def truncated_copy(src: Path, dst: Path, fraction: float = 0.6) -> Path:
    """A copy of the first ``fraction`` of a log's bytes: what a killed writer leaves (no summary)."""
    data = Path(src).read_bytes()
    Path(dst).write_bytes(data[: int(len(data) * fraction)])
    return Path(dst)


def truncated_run(run_dir: Path, dst_dir: Path, fraction: float = 0.6) -> tuple[Path, str]:
    """A copy of a run directory whose largest log was cut short (its writer was killed).

    Returns (the copy, the name of the cut file)."""
    dst_dir, victim = _copy_run(run_dir, dst_dir)
    truncated_copy(victim, dst_dir / victim.name, fraction)
    return dst_dir, victim.name


def _copy_run(run_dir: Path, dst_dir: Path) -> tuple[Path, Path]:
    """Copy a run directory's files (not earlier recoveries) to `dst_dir`; returns (dst_dir, the
    source run's largest log: the one the callers cut or damage)."""
    dst_dir = Path(dst_dir)
    dst_dir.mkdir(parents=True, exist_ok=True)
    logs = [f for f in Path(run_dir).glob("*.mcap") if not f.name.endswith(".recovered.mcap")]
    victim = max(logs, key=lambda f: f.stat().st_size)
    for f in Path(run_dir).iterdir():
        if f.is_file() and not f.name.endswith(".recovered.mcap"):
            shutil.copy(f, dst_dir / f.name)
    return dst_dir, victim


def damaged_run(run_dir: Path, dst_dir: Path) -> tuple[Path, str, int]:
    """A copy of a run directory whose largest log has 100 bytes flipped at a middle chunk's
    offset + 200 (QA's corrupted chunk; the summary stays intact).

    Returns (the copy, the name of the damaged file, the messages of that chunk)."""
    from geol1.protocols.mcap_log import _index_counts
    from mcap.reader import make_reader

    dst_dir, victim = _copy_run(run_dir, dst_dir)
    with open(victim, "rb") as fh:
        summary = make_reader(fh).get_summary()
        cis = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
        ci = cis[len(cis) // 2]
        n = sum((_index_counts(fh, ci.message_index_offsets, summary.channels) or {}).values())
    data = bytearray(victim.read_bytes())
    o = ci.chunk_start_offset + 200
    data[o:o + 100] = bytes(b ^ 0xFF for b in data[o:o + 100])
    (dst_dir / victim.name).write_bytes(bytes(data))
    return dst_dir, victim.name, n


class Served:
    """``geol1 dashboard --log LOG --port P`` (or other source flags, ``log=None`` + ``extra``)
    as a subprocess; `url`, `t_started`, `wait_ready()`, `stop()`."""

    def __init__(
        self, log: Path | None, port: int | None = None, extra: tuple[str, ...] = ()
    ) -> None:
        self.port = port or free_port()
        self.url = f"http://127.0.0.1:{self.port}/"
        self.t_started = time.perf_counter()
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        src = ("--log", str(log)) if log is not None else ()
        self.proc = subprocess.Popen(
            [*geol1_cmd(), "dashboard", *src, "--port", str(self.port), *extra],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
        )
        self.lines: list[str] = []

    def wait_ready(self, timeout: float = 60.0) -> float:
        """Block until the dashboard prints its URL; returns seconds since start."""
        end = time.monotonic() + timeout
        assert self.proc.stdout is not None
        while time.monotonic() < end:
            line = self.proc.stdout.readline()
            if not line:
                if self.proc.poll() is not None:
                    raise RuntimeError("dashboard exited:\n" + "".join(self.lines))
                continue
            self.lines.append(line)
            if line.startswith("geol1 dashboard: http"):
                return time.perf_counter() - self.t_started
        raise TimeoutError("dashboard did not start:\n" + "".join(self.lines))

    def stop(self) -> str:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        rest = self.proc.stdout.read() if self.proc.stdout else ""
        return "".join(self.lines) + (rest or "")


# --- viser wire protocol --------------------------------------------------------------------


def decode_frame(raw: bytes) -> list[dict[str, Any]]:
    """One server -> client websocket frame -> its messages, numpy arrays restored."""
    import msgspec
    import zstandard

    n_inner = int.from_bytes(raw[0:8], "little")
    n_comp = int.from_bytes(raw[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(raw[16 : 16 + n_comp], max_output_size=n_inner)
    obj = msgspec.msgpack.decode(inner)
    bufs = []
    off = 16 + n_comp
    for n in obj.get("binaryBufferLengths", ()):
        off += (8 - off % 8) % 8
        bufs.append(raw[off : off + n])
        off += n

    def restore(v: Any) -> Any:
        if isinstance(v, dict):
            if "__binary_index" in v and "dtype" in v:
                return np.frombuffer(bufs[v["__binary_index"]], dtype=np.dtype(v["dtype"]))
            return {k: restore(x) for k, x in v.items()}
        if isinstance(v, list):
            return [restore(x) for x in v]
        return v

    return [restore(m) for m in obj["messages"]]


class ViserState:
    """What a client has been told: scene nodes by name, GUI components by uuid (props merged)."""

    def __init__(self) -> None:
        self.scene: dict[str, dict[str, Any]] = {}
        self.gui: dict[str, dict[str, Any]] = {}
        self.types: dict[str, int] = {}
        self.history: list[dict[str, Any]] = []

    def apply(self, m: dict[str, Any]) -> None:
        typ = m["type"]
        self.types[typ] = self.types.get(typ, 0) + 1
        self.history.append(m)
        if typ == "RemoveSceneNodeMessage":
            self.scene.pop(m["name"], None)
        elif typ == "GuiRemoveMessage":
            self.gui.pop(m["uuid"], None)
        elif typ == "SetPositionMessage":
            self.scene.setdefault(m["name"], {})["position"] = np.asarray(m["position"], float)
        elif typ == "SetOrientationMessage":
            self.scene.setdefault(m["name"], {})["wxyz"] = np.asarray(m["wxyz"], float)
        elif typ == "SetSceneNodeVisibilityMessage":
            self.scene.setdefault(m["name"], {})["visible"] = m["visible"]
        elif typ == "SceneNodeUpdateMessage":
            self.scene.setdefault(m["name"], {}).setdefault("props", {}).update(m["updates"])
        elif typ == "GuiUpdateMessage":
            g = self.gui.setdefault(m["uuid"], {"type": "?", "props": {}})
            for k, v in m["updates"].items():
                if k == "value":
                    g["value"] = v
                else:
                    g["props"][k] = v
        elif typ.startswith("Gui") and "uuid" in m and "props" in m:
            self.gui[m["uuid"]] = {"type": typ, "props": dict(m["props"]), "value": m.get("value")}
        elif "name" in m and "props" in m and typ.endswith("Message"):
            node = self.scene.setdefault(m["name"], {})
            node["type"] = typ
            node["props"] = dict(m["props"])

    def gui_of(self, typ: str) -> dict[str, dict[str, Any]]:
        return {u: g for u, g in self.gui.items() if g["type"] == typ}

    def find_gui(self, typ: str, label: str) -> str:
        for u, g in self.gui_of(typ).items():
            if g["props"].get("label") == label:
                return u
        raise KeyError(f"no {typ} labelled {label!r}")


class ViserClient:
    """A minimal viser 1.1 websocket client (asyncio): receive state, send GUI updates."""

    def __init__(self, url: str) -> None:
        self.url = url.replace("http://", "ws://").rstrip("/")
        self.state = ViserState()
        self.ws: Any = None

    async def __aenter__(self) -> ViserClient:
        import viser
        import websockets

        self.ws = await websockets.connect(
            self.url, subprotocols=[f"viser-v{viser.__version__}"], max_size=None, open_timeout=20
        )
        # viser counts a client as connected after its first camera message
        await self.send(
            {
                "type": "ViewerCameraMessage",
                "wxyz": [1.0, 0.0, 0.0, 0.0],
                "position": [-3.0, -3.0, 3.0],
                "fov": 1.0,
                "near": 0.01,
                "far": 1000.0,
                "image_height": 800,
                "image_width": 1280,
                "look_at": [0.0, 0.0, 1.0],
                "up_direction": [0.0, 0.0, 1.0],
            }
        )
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.ws.close()

    async def send(self, msg: dict[str, Any]) -> None:
        import msgspec

        await self.ws.send(msgspec.msgpack.encode(msg))

    async def set_value(self, uuid: str, value: Any) -> None:
        await self.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}})

    async def pump(self, seconds: float) -> None:
        """Apply every message arriving within ``seconds``."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                raw = await asyncio.wait_for(self.ws.recv(), left)
            except TimeoutError:
                return
            for m in decode_frame(raw):
                self.state.apply(m)

    async def until(self, pred: Any, timeout: float = 20.0) -> bool:
        """Apply messages until ``pred(state)`` holds (True) or the timeout passes (False)."""
        end = time.monotonic() + timeout
        while not pred(self.state):
            left = end - time.monotonic()
            if left <= 0:
                return False
            try:
                raw = await asyncio.wait_for(self.ws.recv(), left)
            except TimeoutError:
                return False
            for m in decode_frame(raw):
                self.state.apply(m)
        return True


def playhead_of(props: dict[str, Any]) -> float:
    """The playhead time (s from start) of a uPlot's props: its third axis' only split
    (`app.playhead_axes`)."""
    return float(props["axes"][2]["splits"][0])


#: viser registers each chart under window.__viserTestpoints.uplots when it is created, but its
#: App may later replace __viserTestpoints with a fresh object (a race in viser 1.1.1): this init
#: script keeps `uplots` across that replacement.
KEEP_UPLOT_TESTPOINTS = """(() => { let tp;
  Object.defineProperty(window, "__viserTestpoints", { configurable: true,
    get() { return tp; },
    set(v) { if (v && tp && tp.uplots && !v.uplots) v.uplots = tp.uplots; tp = v; } }); })();"""

#: the playhead read in the browser from viser's uPlot testpoints (a list: one per chart)
PLAYHEAD_JS = """() => Object.values(window.__viserTestpoints?.uplots ?? {}).map(u => {
  const a = u.chart.axes[2]; return a && a._splits && a._splits.length ? a._splits[0] : NaN; })"""


def chromium_path() -> str | None:
    for p in ("/usr/bin/chromium", shutil.which("chromium") or ""):
        if p and os.path.exists(p):
            return p
    return None


CHROMIUM_ARGS = (
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--no-first-run",
)


def image_stats(path: Path) -> tuple[int, float]:
    """(colours, top-colour fraction) of a 320x200 downscale — the acceptance check's measure."""
    from PIL import Image

    im = Image.open(path).convert("RGB").resize((320, 200))
    counts = sorted(im.getcolors(320 * 200), reverse=True)
    return len(counts), counts[0][0] / (320 * 200)
