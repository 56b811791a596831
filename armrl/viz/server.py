"""The meshcat server of a :class:`~armrl.viz.viewer.Viewer`: a subprocess, and the window
a client talks to it through.

meshcat 0.3.2's own server start (``meshcat.Visualizer()``) is not used, because,
as measured here,

* its web server listens on every interface (tornado's ``listen(port)``);
  armrl's listens on ``127.0.0.1`` unless another address is asked for, and its
  ZeroMQ command socket is always on ``127.0.0.1``;
* the server's stdout and stderr are pipes nobody reads, so it hangs for good
  after about 64 KiB of log; armrl's server sends its two address lines through
  a pipe, then points its stdout at ``/dev/null``, and its stderr goes to a
  temporary file (read back only if it fails to start);
* the server is orphaned when its client dies of SIGTERM.  armrl stops its
  servers on normal exit and on exceptions (``atexit``, and the
  :func:`weakref.finalize` of :class:`~armrl.viz.viewer.Viewer`), on Ctrl-C
  (``KeyboardInterrupt`` unwinds to ``atexit``) and on SIGTERM and SIGHUP (handlers
  that stop the servers and then chain to the handlers they replaced); a server whose
  client dies of SIGKILL notices within half a second that its parent is gone and exits.

``Visualizer.close()`` (AttributeError in 0.3.2) and ``get_image()`` (blocks
forever without a browser) are not used.  Every request to the server has a
timeout (:func:`connect_window`), so a dead or stuck server raises
:class:`ViewerError` instead of blocking.

The server runs as ``python -m armrl.viz.server --serve``.
"""

from __future__ import annotations

import argparse
import atexit
import errno
import os
import select
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path

DEFAULT_HOST = "127.0.0.1"
START_TIMEOUT = 30.0


class ViewerError(RuntimeError):
    """The meshcat server could not be started or stopped answering."""


def _url_host(host: str) -> str:
    if host in ("", "0.0.0.0", "::"):
        return "127.0.0.1"
    return f"[{host}]" if ":" in host else host


def _serve(argv: Sequence[str] | None = None) -> None:
    """Run a meshcat server (the child process of :class:`MeshcatServer`)."""
    parser = argparse.ArgumentParser(prog="python -m armrl.viz.server --serve")
    parser.add_argument("--serve", action="store_true")
    parser.add_argument("--host", default=DEFAULT_HOST)
    parser.add_argument("--port", type=int, default=None)
    parser.add_argument("--parent", type=int, default=None)
    args = parser.parse_args(argv)

    import tornado.ioloop
    from meshcat.servers.zmqserver import ZMQWebSocketBridge

    class Bridge(ZMQWebSocketBridge):
        def make_app(self):
            app = super().make_app()
            listen = app.listen

            def bound(port, **kwargs):  # meshcat listens on every interface
                try:
                    return listen(port, address=args.host, **kwargs)
                except OSError as exc:
                    if exc.errno == errno.EADDRINUSE:
                        raise  # meshcat tries the next port
                    # anything else ends meshcat's search at once
                    raise RuntimeError(f"cannot listen on {args.host}:{port}: {exc}") from None

            app.listen = bound
            return app

    bridge = Bridge(host="127.0.0.1", port=args.port)  # ZeroMQ on the loopback only
    web_url = f"http://{_url_host(args.host)}:{bridge.fileserver_port}/static/"
    sys.stdout.write(f"zmq_url={bridge.zmq_url}\nweb_url={web_url}\n")
    sys.stdout.flush()
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)  # the client closes its end of the pipe now

    if args.parent is not None:

        def watch() -> None:
            if os.getppid() != args.parent:
                tornado.ioloop.IOLoop.current().stop()

        tornado.ioloop.PeriodicCallback(watch, 500).start()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the client stops it
    bridge.run()


class MeshcatServer:
    """A meshcat server subprocess with its two URLs; :meth:`stop` ends it."""

    def __init__(self, host: str, port: int | None, timeout: float = START_TIMEOUT) -> None:
        cmd = [sys.executable, "-u", "-m", "armrl.viz.server", "--serve", "--host", host]
        if port is not None:
            cmd += ["--port", str(int(port))]
        cmd += ["--parent", str(os.getpid())]
        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[2])  # the folder holding armrl/
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
        self._log = tempfile.TemporaryFile()
        self.proc = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=self._log,
            env=env,
            start_new_session=True,  # Ctrl-C reaches the client, which stops the server
        )
        _register(self)
        try:
            lines = self._read_urls(timeout)
        except BaseException:
            self.stop()
            raise
        self.zmq_url = lines["zmq_url"]
        self.web_url = lines["web_url"]

    def _read_urls(self, timeout: float) -> dict[str, str]:
        fd = self.proc.stdout.fileno()
        buf, deadline = b"", time.monotonic() + timeout
        try:
            while buf.count(b"\n") < 2:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise ViewerError(f"the meshcat server did not start within {timeout:g} s")
                ready, _, _ = select.select([fd], [], [], min(left, 0.5))
                if ready:
                    chunk = os.read(fd, 4096)
                    if not chunk:
                        self.proc.wait(timeout=5)
                        last = (self.log_tail().splitlines() or [""])[-1]
                        raise ViewerError(
                            f"the meshcat server exited with code {self.proc.returncode}: {last}"
                        )
                    buf += chunk
        finally:
            self.proc.stdout.close()
        out = {}
        for line in buf.decode("utf-8", "replace").splitlines():
            key, _, value = line.partition("=")
            out[key.strip()] = value.strip()
        if "zmq_url" not in out or "web_url" not in out:
            raise ViewerError(f"unexpected output of the meshcat server: {buf[:200]!r}")
        return out

    def log_tail(self, size: int = 600) -> str:
        """The end of the server's stderr."""
        try:
            self._log.seek(0, os.SEEK_END)
            end = self._log.tell()
            self._log.seek(max(0, end - size))
            return self._log.read().decode("utf-8", "replace").strip()
        except (OSError, ValueError):
            return ""

    @property
    def pid(self) -> int:
        """The server's process id."""
        return self.proc.pid

    def alive(self) -> bool:
        """Whether the server process is still running."""
        return self.proc.poll() is None

    def stop(self, timeout: float = 3.0) -> None:
        """End the server (SIGTERM, then SIGKILL) and reap it; safe to call twice."""
        _SERVERS.discard(self)
        proc = self.proc
        if proc.poll() is None:
            for sig in (signal.SIGTERM, signal.SIGCONT):  # a stopped server needs SIGCONT
                try:
                    proc.send_signal(sig)
                except OSError:
                    pass
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=timeout)
        try:
            self._log.close()
        except OSError:
            pass


_SERVERS: set[MeshcatServer] = set()
_INSTALLED = False


def _stop_all() -> None:
    for server in list(_SERVERS):
        try:
            server.stop()
        except Exception:  # at exit, stop as many as possible
            pass


def _on_signal(signum, frame, previous) -> None:
    _stop_all()
    if callable(previous):
        previous(signum, frame)
        return
    # the default action: restore it and deliver the signal again
    signal.signal(signum, signal.SIG_DFL)
    os.kill(os.getpid(), signum)


def _register(server: MeshcatServer) -> None:
    """Track a server; install the exit handler once and the signal handlers where missing."""
    global _INSTALLED
    _SERVERS.add(server)
    if not _INSTALLED:
        _INSTALLED = True
        atexit.register(_stop_all)
    if threading.current_thread() is not threading.main_thread():
        return  # signal handlers can only be set from the main thread
    for sig in (signal.SIGTERM, signal.SIGHUP):
        previous = signal.getsignal(sig)
        if previous is signal.SIG_IGN or getattr(previous, "_armrl_viewer", False):
            continue  # ignored, or ours already (someone may have put theirs back since)

        def handler(signum, frame, previous=previous):
            _on_signal(signum, frame, previous)

        handler._armrl_viewer = True
        signal.signal(sig, handler)


def connect_window(zmq_url: str, web_url: str, timeout: float):
    """A meshcat ``ViewerWindow`` on an existing server, with request timeouts."""
    import zmq
    from meshcat.visualizer import ViewerWindow

    class Window(ViewerWindow):
        def __init__(self) -> None:  # no server start, no print, no blocking request
            self.server_proc = None
            self.zmq_url, self.web_url = zmq_url, web_url
            self.timeout = timeout
            self.connect_zmq()

        def connect_zmq(self) -> None:
            sock = self.context.socket(zmq.REQ)
            sock.setsockopt(zmq.LINGER, 0)
            sock.setsockopt(zmq.RCVTIMEO, int(self.timeout * 1000))
            sock.setsockopt(zmq.SNDTIMEO, int(self.timeout * 1000))
            sock.connect(self.zmq_url)
            self.zmq_socket = sock

        def set_timeout(self, seconds: float) -> None:
            self.timeout = seconds
            self.zmq_socket.setsockopt(zmq.RCVTIMEO, int(seconds * 1000))
            self.zmq_socket.setsockopt(zmq.SNDTIMEO, int(seconds * 1000))

        def close(self) -> None:
            self.zmq_socket.close(linger=0)

    return Window()


if __name__ == "__main__":
    if "--serve" in sys.argv[1:]:
        _serve()
    else:
        sys.exit("usage: python -m armrl.viz.server --serve [--host H] [--port P] [--parent PID]")
