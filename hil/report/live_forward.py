"""The live view of a run inside a `hil sandbox` guest, served on the host.

A guest (User-Mode Linux, QEMU) has a loopback of its own: nothing in it forwards a port
to the host's, so a server the guest's `hil run --live` started would be out of the
viewer's reach. The folders are the host's, though (hostfs, virtme's shares), and so is
the sandbox's work dir, which the guest finds in HIL_SANDBOX_LIVE_DIR. There the guest's
run asks for a live view (`live-ID.json`: its folder, scenario, prefix, rate, port,
linger), and `hil sandbox` on the host starts it (hil.report.live.LiveProcess following the
folder, on 127.0.0.1 of the host) and answers with its port (`live-ID.port`, or
`live-ID.error`); `live-ID.viewer` exists while a viewer is subscribed (--live-wait);
`live-ID.start` once the run has cleared its folder, `live-ID.done` at its end.

Every file is written whole under a temporary name and renamed: the other side never
reads half of one. Standard library only at import: `hil sandbox` imports it for
every boot."""
from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path

ENV = "HIL_SANDBOX_LIVE_DIR"
ANSWER_TIMEOUT_S = 60.0       # for the host to start the server (spawning it takes ~1 s)
POLL_S = 0.05


def _put(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def forwarding_dir() -> Path | None:
    """The sandbox's work dir when this process runs in a guest that forwards, else None."""
    d = os.environ.get(ENV)
    return Path(d) if d and Path(d).is_dir() else None


class GuestLive:
    """In the guest, what hil.report.live.LiveProcess is on the host, for a run of processes:
    url(), wait_for_viewer(), start(), stop(); the server is the host's."""

    def __init__(self, where: Path, sc, prefix: str, rate_hz: float, port: int,
                 folder: Path, linger_s: float):
        from ..errors import UserError
        self.base = where / f"live-{os.getpid()}-{int(time.monotonic() * 1000)}"
        _put(self.base.with_suffix(".json"), json.dumps({
            "scenario": str(Path(sc.path).resolve()), "prefix": prefix, "rate_hz": rate_hz,
            "port": port, "folder": str(Path(folder).resolve()), "linger_s": linger_s}))
        deadline = time.monotonic() + ANSWER_TIMEOUT_S
        port_file, err_file = self.base.with_suffix(".port"), self.base.with_suffix(".error")
        while not port_file.exists():
            if err_file.exists():
                raise UserError(err_file.read_text().strip())
            if time.monotonic() > deadline:
                raise UserError(f"--live: the host's hil sandbox did not start the live view "
                                f"within {ANSWER_TIMEOUT_S:g} s")
            time.sleep(POLL_S)
        self.port = int(port_file.read_text())
        self.closed = False

    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    def subscribed(self) -> bool:
        return self.base.with_suffix(".viewer").exists()

    def wait_for_viewer(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while not self.subscribed():
            if time.monotonic() >= deadline:
                return False
            time.sleep(POLL_S)
        return True

    def start(self) -> None:
        _put(self.base.with_suffix(".start"), "")

    def stop(self) -> None:
        if not self.closed:
            self.closed = True
            _put(self.base.with_suffix(".done"), "")

    close = stop


class HostForward(threading.Thread):
    """On the host, beside a guest's boot: serves each live view the guest asks for."""

    def __init__(self, workdir: Path, log=None):
        super().__init__(daemon=True, name="hil-live-forward")
        self.dir = Path(workdir)
        self.log = log
        self.views: dict[str, dict] = {}     # request id -> {"live", "started", "closer"}
        self.stopping = threading.Event()

    def run(self) -> None:
        while not self.stopping.is_set():
            self.step()
            self.stopping.wait(POLL_S)
        self.step()

    def step(self) -> None:
        for req in sorted(self.dir.glob("live-*.json")):
            rid = req.stem
            if rid not in self.views:
                self.views[rid] = self._open(req)
        for rid, v in self.views.items():
            live = v["live"]
            if live is None or v["closer"] is not None:
                continue
            base = self.dir / rid
            if not v["started"] and base.with_suffix(".start").exists():
                live.start()
                v["started"] = True
            viewer = base.with_suffix(".viewer")
            if live.subscribed() and not viewer.exists():
                _put(viewer, "")
            elif not live.subscribed() and viewer.exists():
                viewer.unlink(missing_ok=True)
            if base.with_suffix(".done").exists():
                v["closer"] = threading.Thread(target=live.close, daemon=True)
                v["closer"].start()

    def _open(self, req: Path) -> dict:
        from . import live
        from ..errors import UserError
        from ..scenarios import load_scenario
        base = req.with_suffix("")
        try:
            r = json.loads(req.read_text())
            lp = live.LiveProcess(load_scenario(r["scenario"]), r["prefix"], r["rate_hz"],
                                  r["port"], folder=Path(r["folder"]), linger_s=r["linger_s"])
        except (UserError, OSError, ValueError, KeyError) as exc:
            _put(base.with_suffix(".error"), str(exc))
            return {"live": None, "started": False, "closer": None}
        if self.log:
            self.log(f"hil sandbox: live view of the guest's run on {lp.url()}, served here "
                     f"(following {r['folder']})")
        _put(base.with_suffix(".port"), str(lp.port))
        return {"live": lp, "started": False, "closer": None}

    def close(self) -> None:
        """The guest has ended: each view sends what it still has, then stops."""
        self.stopping.set()
        if self.is_alive():
            self.join(timeout=10)
        for v in self.views.values():
            if v["live"] is None:
                continue
            if v["closer"] is not None:
                v["closer"].join()
            else:                       # the guest's run ended without a word
                v["live"].close()
