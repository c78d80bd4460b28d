"""Live monitoring: the causal decoding of ``ctxlog annotate`` while the robot runs.

Public API::

    from ctxlog.live import Monitor
    mon = Monitor(load_model("model.json"), margin=0)      # risk=FailureRisk.load(...) optional
    for alert in mon.update({"left": kin_left, "right": kin_right}):   # Kinematics rows
        print(alert.kind, alert.t_ns, alert.message)
    mon.finish()                                             # closes the open violations

See docs/live.md (ROS 1 / ROS 2 subscriber callbacks, ``ctxlog monitor --follow``).
"""

from .monitor import ALERT_KINDS, Alert, Monitor

__all__ = ["ALERT_KINDS", "Alert", "Monitor"]
