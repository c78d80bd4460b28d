"""Live alerts where people look: the Foxglove app (WebSocket) and a Rerun viewer (gRPC).

Both are optional extras (``pip install 'ctxlog[foxglove]'`` / ``'ctxlog[rerun]'``) imported
only when a stream is opened. Each stream takes the monitor's input samples (decimated to
``kinematics_hz``) and its alerts:

- :class:`FoxgloveStream` serves, with the official ``foxglove-sdk`` package, a WebSocket
  server (loopback by default) with the topics ``/kinematics/left|right`` (JSON: position
  m, grasper rad, the causal subtask), ``/ctxlog/alerts`` (``foxglove.Log``: one line per
  alert, WARNING for violations, ERROR for a predicted failure) and ``/ctxlog/alert_events``
  (JSON: :meth:`Alert.to_dict`); connect the Foxglove app to ``ws://HOST:PORT``.
- :class:`RerunStream` sends to a Rerun viewer's gRPC proxy (``rerun+http://HOST:PORT/proxy``):
  ``kinematics/<arm>/{x,y,z,grasper}`` scalars and ``alerts`` text logs, on the ``log_time``
  timeline (the samples' time).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from ..errors import CtxlogError
from ..log import Analysis, Kinematics, Topic
from .monitor import Alert

LEVEL = {"subtask": "INFO", "violation_start": "WARNING", "violation_end": "INFO", "predicted_failure": "ERROR"}


class StreamError(CtxlogError):
    """An optional stream cannot start (extra not installed, port taken)."""


def _need(module: str, extra: str) -> Any:
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError:
        raise StreamError(f"--{extra} needs the optional package {module!r}: pip install 'ctxlog[{extra}]'") from None


class FoxgloveStream:
    """A Foxglove WebSocket server carrying the live kinematics and alerts.

    Args:
        host, port: where to listen (``port=0``: any free port, see :attr:`port`).
        kinematics_hz: rate the kinematics are sent at (Hz; every n-th sample).
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, kinematics_hz: float = 100.0) -> None:
        fg = _need("foxglove", "foxglove")
        from foxglove.channels import LogChannel

        self._fg = fg
        self.ctx = fg.Context()
        try:
            self.server = fg.start_server(name="ctxlog monitor", host=host, port=port, context=self.ctx)
        except Exception as err:  # the SDK raises its own error types for a taken port
            raise StreamError(f"foxglove: cannot serve on {host}:{port}: {err}") from err
        self.port = int(self.server.port)
        self.kinematics_hz = kinematics_hz
        self._log = LogChannel(Analysis.ALERTS, context=self.ctx)
        self._events = fg.Channel(Analysis.ALERT_EVENTS, message_encoding="json", context=self.ctx,
                                  schema={"type": "object", "title": "ctxlog.Alert"})
        self._kin: dict[str, Any] = {}
        self._every = 1
        self._n = 0

    def kinematics(self, arms: Mapping[str, Kinematics], subtask: int | None, rate_hz: float | None) -> None:
        """Send every n-th sample of ``arms`` (SI units) with the subtask in force."""
        if rate_hz:
            self._every = max(1, round(rate_hz / self.kinematics_hz))
        for arm, k in arms.items():
            ch = self._kin.get(arm)
            if ch is None:
                ch = self._kin[arm] = self._fg.Channel(Topic.kinematics(arm), message_encoding="json", context=self.ctx,
                                                       schema={"type": "object", "title": "ctxlog.LiveKinematics"})
            for i in range(len(k)):
                if (self._n + i) % self._every:
                    continue
                msg: dict[str, Any] = {"t_ns": int(k.t_ns[i]), "subtask": subtask}
                if k.position is not None:
                    msg["position"] = dict(zip("xyz", map(float, k.position[i]), strict=True))
                if k.grasper_angle is not None:
                    msg["grasper_angle"] = float(k.grasper_angle[i])
                ch.log(msg, log_time=int(k.t_ns[i]))
        self._n += len(next(iter(arms.values()))) if arms else 0

    def alerts(self, alerts: Iterable[Alert]) -> None:
        from foxglove.messages import Log, LogLevel, Timestamp

        for a in alerts:
            lvl = getattr(LogLevel, LEVEL.get(a.kind, "INFO").capitalize(), LogLevel.Info)
            self._log.log(Log(timestamp=Timestamp(a.t_ns // 10**9, a.t_ns % 10**9), level=lvl,
                              message=a.message, name=f"ctxlog.{a.kind}"), log_time=a.detected_ns)
            self._events.log(json.loads(json.dumps(a.to_dict())), log_time=a.detected_ns)

    def close(self) -> None:
        self.server.stop()


class RerunStream:
    """Streams the monitor view to a Rerun viewer (or anything serving Rerun's gRPC proxy).

    Args:
        url: the viewer's proxy, e.g. ``rerun+http://127.0.0.1:9876/proxy`` (None: the default).
        kinematics_hz: rate the kinematics scalars are sent at (Hz).
    """

    def __init__(self, url: str | None = None, kinematics_hz: float = 100.0, application_id: str = "ctxlog_monitor"
                 ) -> None:
        rr = _need("rerun", "rerun")
        self._rr = rr
        self.rec = rr.RecordingStream(application_id)
        try:
            self.rec.connect_grpc(url)
        except Exception as err:  # rerun raises its own error types for a bad URL
            raise StreamError(f"rerun: cannot connect to {url or 'the default viewer'}: {err}") from err
        self.kinematics_hz = kinematics_hz
        self._every = 1
        self._n = 0

    def kinematics(self, arms: Mapping[str, Kinematics], subtask: int | None, rate_hz: float | None) -> None:
        rr = self._rr
        if rate_hz:
            self._every = max(1, round(rate_hz / self.kinematics_hz))
        for arm, k in arms.items():
            sel = np.flatnonzero((np.arange(self._n, self._n + len(k)) % self._every) == 0)
            if not len(sel):
                continue
            times = rr.TimeColumn("log_time", timestamp=k.t_ns[sel].astype("datetime64[ns]"))
            cols = {} if k.position is None else {c: k.position[sel, i] for i, c in enumerate("xyz")}
            if k.grasper_angle is not None:
                cols["grasper"] = k.grasper_angle[sel]
            for name, v in cols.items():
                self.rec.send_columns(f"kinematics/{arm}/{name}", indexes=[times],
                                      columns=rr.Scalars.columns(scalars=v))
        self._n += len(next(iter(arms.values()))) if arms else 0

    def alerts(self, alerts: Iterable[Alert]) -> None:
        rr = self._rr
        for a in alerts:
            self.rec.set_time("log_time", timestamp=np.datetime64(a.t_ns, "ns"))
            self.rec.log("alerts", rr.TextLog(f"{a.kind}: {a.message}", level=LEVEL.get(a.kind, "INFO")))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()


__all__ = ["FoxgloveStream", "RerunStream", "StreamError"]
