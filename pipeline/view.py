"""`jawlab view FILE`: open a Rerun recording in the native viewer, or say how where there is no display.

Also the headless viewer used by the tests (`headless_viewer`): the real native viewer,
rendering off-screen (software Vulkan is enough), bound to 127.0.0.1 on a free port,
driven through `rerun.experimental.ViewerClient`.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Iterator
from pathlib import Path

from jawcore.atomic import check_output_file
from jawcore.errors import InputError

VULKAN_ICD_DIRS = ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d")


def viewer_executable() -> Path | None:
    """The native viewer binary shipped with rerun-sdk (not its Python wrapper), or `rerun` on PATH."""
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).parent / ("rerun.exe" if os.name == "nt" else "rerun")
        if exe.is_file():
            return exe
    except ImportError:
        pass
    found = shutil.which("rerun")
    return Path(found) if found else None


def has_display() -> bool:
    """Whether a window can be opened here (an X11 or Wayland display, or macOS / Windows)."""
    if sys.platform in ("darwin", "win32"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def software_vulkan() -> str | None:
    """Why no Vulkan driver can render here, or None when one is installed (ICD file present)."""
    if sys.platform != "linux":
        return None
    for d in VULKAN_ICD_DIRS:
        if Path(d).is_dir() and any(Path(d).glob("*.json")):
            return None
    return ("no Vulkan driver installed (no ICD file in /usr/share/vulkan/icd.d): "
            "on Debian/Ubuntu `apt-get install -y mesa-vulkan-drivers` gives a software one")


def check_recording(path: Path) -> None:
    """Raise InputError unless `path` is a complete .rrd file (with its footer)."""
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    import rerun.chunk as rrc

    # A cut file also makes the reader warn that it has no footer: the error below says it once.
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        try:
            rrc.RrdReader(str(path)).recordings()
        except Exception as exc:  # the reader raises several types on a bad file
            raise InputError(f"{path}: not a complete Rerun recording ({exc})") from None


def run(args) -> int:
    path = Path(args.file)
    if getattr(args, "screenshot", None) is not None:
        check_output_file(args.screenshot, "--screenshot")  # before the viewer starts
    check_recording(path)
    if getattr(args, "screenshot", None) is not None:
        seconds = screenshot(path, Path(args.screenshot), getattr(args, "time", None))
        print(f"Rendered {path} at {seconds:.3f} s into {args.screenshot}")
        return 0
    exe = viewer_executable()
    if exe is None:
        raise InputError("the Rerun viewer is not installed (pip install rerun-sdk)")
    if not has_display():
        print(
            f"No display here (DISPLAY / WAYLAND_DISPLAY unset), so no viewer window can open.\n"
            f"Copy {path} to a machine with a display and run `rerun {path.name}` there "
            f"(pip install rerun-sdk==0.41.*), or open it in the web viewer at https://rerun.io/viewer.\n"
            f"A screenshot without a display: jawlab view {path} --screenshot shot.png [--time SECONDS]"
        )
        return 0
    # The viewer runs on its own; this command returns once it has started.
    subprocess.Popen([str(exe), str(path)], start_new_session=True)
    print(f"Opened {path} in the Rerun viewer.")
    if shutil.which("ffmpeg") is None:
        print("note: the viewer decodes AV1 videos itself (jawlab's default); H.264 ones need ffmpeg >= 5.1 on PATH")
    return 0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ViewerUnavailable(InputError, RuntimeError):
    """This machine cannot run the Rerun viewer (no viewer binary, no graphics adapter such as
    a Vulkan driver, or it did not start): the user's environment, not a bug, so exit 2."""


@contextlib.contextmanager
def headless_viewer(timeout_s: float = 30.0, window_size: str = "1280x720") -> Iterator[object]:
    """A headless native viewer on 127.0.0.1, yielded as a connected `ViewerClient`; stopped after.

    Raises ViewerUnavailable when no viewer binary or graphics adapter is available.
    """
    from rerun.experimental import ViewerClient

    exe = viewer_executable()
    if exe is None:
        raise ViewerUnavailable("no Rerun viewer binary found beside this Python (reinstall rerun-sdk)")
    port = free_port()
    env = dict(os.environ, RUST_LOG=os.environ.get("RUST_LOG", "warn"))
    log = tempfile.TemporaryFile()  # not a pipe: a full pipe would block the viewer
    proc = subprocess.Popen(
        [str(exe), "--headless", "--bind", "127.0.0.1", "--port", str(port), "--hide-welcome-screen",
         "--window-size", window_size, "--threads", "2"],
        stdout=log, stderr=log, env=env,
    )
    try:
        client = None
        deadline = time.monotonic() + timeout_s
        while client is None:
            if proc.poll() is not None:
                log.seek(0)
                err = log.read().decode(errors="replace")
                raise ViewerUnavailable(f"the headless viewer exited ({proc.returncode}; a Vulkan driver is needed, "
                                        f"e.g. Debian's mesa-vulkan-drivers): {' '.join(err.split())[-300:]}")
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=0.2):
                    pass
                client = ViewerClient.connect(f"rerun+http://127.0.0.1:{port}/proxy")
                client.get_state()
            except Exception:
                client = None
                if time.monotonic() > deadline:
                    raise ViewerUnavailable(f"the headless viewer did not answer within {timeout_s:g} s") from None
                time.sleep(0.1)
        yield client
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        log.close()


def patiently(call, *args, tries: int = 4, **kwargs):
    """`call(*args, **kwargs)` on a ViewerClient, tried again when the viewer is too busy to answer
    in time (its own deadline, e.g. 15 s to paint a screenshot, on a loaded machine)."""
    for attempt in range(tries):
        try:
            return call(*args, **kwargs)
        except TimeoutError:
            if attempt == tries - 1:
                raise


def open_and_wait(client, path: Path, timeout_s: float = 60.0):
    """Open `path` in a ViewerClient and wait until it is loaded and shown; its state."""
    opened = set(patiently(client.open, str(Path(path).resolve())).store_ids)
    deadline = time.monotonic() + timeout_s
    while True:
        state = patiently(client.get_state)
        # A file the viewer streams from its own server answers with no store id until loaded.
        if not state.loading and state.views and (state.active_recording in opened or not opened):
            return state
        if time.monotonic() > deadline:
            raise ViewerUnavailable(f"{path}: the viewer had not finished loading it after {timeout_s:g} s "
                                    f"({state.loading}); a machine this slow cannot take the screenshot")
        time.sleep(0.1)


def _same_picture(a: bytes, b: bytes) -> bool:
    """Two PNG screenshots that differ by less than half a grey level on average."""
    import cv2
    import numpy as np

    x = cv2.imdecode(np.frombuffer(a, np.uint8), cv2.IMREAD_GRAYSCALE)
    y = cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_GRAYSCALE)
    return x is not None and y is not None and x.shape == y.shape and float(cv2.absdiff(x, y).mean()) < 0.5


def screenshot(path: Path, png: Path, seconds: float | None = None, settle_s: float = 1.0) -> float:
    """Render `path` off-screen with the real viewer and save its window as `png`.

    The time cursor goes to `seconds` on the recording's first duration timeline (the
    capture's `time`, else `sim_time`), by default its middle. The viewer decodes video
    and fetches data in the background, so the window is captured once two screenshots
    `settle_s` apart agree (or after four). Returns the time shown (s).
    """
    reason = software_vulkan()
    if reason:
        raise InputError(f"cannot render {path} here: {reason}")
    with headless_viewer() as client:
        state = open_and_wait(client, path)
        timelines = {t.name: t for t in state.recordings[0].timelines}
        name = next((n for n in ("time", "sim_time") if n in timelines),
                    next((n for n, t in timelines.items() if t.time_type == "duration"), None))
        if name is not None:
            t = timelines[name]
            if seconds is None:
                seconds = 0.5 * (t.start + t.end) * 1e-9
            client.set_time(name, duration=float(seconds), play_state="paused")
        previous = None
        for _ in range(4):
            time.sleep(settle_s)
            image = client.take_screenshot()
            if previous is not None and _same_picture(image, previous):
                break
            previous = image
        from .files import atomic_path  # it makes png's folder

        with atomic_path(png) as tmp:
            tmp.write_bytes(image)
    return float(seconds or 0.0)


# --- walking a recording's layout -------------------------------------------------------------

def _container(doc: dict, key: str) -> dict:
    return doc.get(key, {}).get("ContainerBlueprint", {})


def tab_paths(doc: dict) -> list[list[tuple[str, str]]]:
    """Every leaf tab of a blueprint (as `ViewerClient.get_blueprint` reads it): for each, the
    (Tabs container, chosen content) pairs that show it, outermost first. A layout without
    tabs has one entry, the empty list."""
    root = "/container/" + doc["/viewport"]["ViewportBlueprint"]["root_container"]

    def walk(key: str) -> list[list[tuple[str, str]]]:
        c = _container(doc, key)
        if not c:
            return [[]]
        if c.get("container_kind") == "Tabs":
            return [[(key, child), *rest] for child in c.get("contents", []) for rest in walk(child)]
        out = [[]]
        for child in c.get("contents", []):  # tabs nested inside a split: each chosen in turn
            below = [p for p in walk(child) if p]
            out += below
        return [p for p in out if p] or [[]]

    return walk(root)


def tab_name(doc: dict, path: list[tuple[str, str]]) -> str:
    """"Subject S1 / Workspace S1": the display names along a tab path."""
    return " / ".join(_container(doc, child).get("display_name") or doc.get(child, {}).get(
        "ViewBlueprint", {}).get("display_name", child) for _, child in path) or "(no tabs)"


def show_tab(client, doc: dict, path: list[tuple[str, str]], store_id) -> None:
    """Make the tabs along `path` the active ones (the rest of the blueprint unchanged)."""
    for tabs, child in path:
        doc[tabs]["ContainerBlueprint"]["active_tab"] = child
    patiently(client.set_blueprint, doc, store_id=store_id)
