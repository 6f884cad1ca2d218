"""The shim's control channel protocol: JSON over UDP on 127.0.0.1 (light: no numpy,
no pymavlink, so ``python -m sim.autopilot fault ...`` starts fast).

Request ``{"op": "drop_link", "duration_s": 1.0, "direction": "tx"}``; reply
``{"ok": true, "result": ...}`` or ``{"ok": false, "error": "..."}``. The operations are
the fault hooks and queries of :class:`sim.autopilot.runner.Autopilot`.
"""

from __future__ import annotations

import json
import socket
from typing import Any

#: operations the control channel accepts (method name: argument names)
CONTROL_OPS: dict[str, tuple[str, ...]] = {
    "status": (),
    "drop_link": ("duration_s", "direction"),
    "delay_link": ("duration_s", "delay_s", "direction"),
    "set_packet_loss": ("probability", "direction"),
    "set_jitter": ("max_s", "direction"),
    "stop_heartbeats": ("duration_s",),
    "resume_heartbeats": (),
    "clear_faults": (),
    "restart": ("downtime_s",),
    "fail_motor": ("motor_number", "efficiency"),
    "restore_motors": (),
    "set_wind": ("wind_enu_m_s",),
    "gust": ("wind_enu_m_s", "duration_s"),
    "push": ("force_enu_N", "duration_s"),
    "set_payload": ("mass_kg", "position_flu_m"),
    "refuse_mode": ("mode", "count"),
    "setpoint_log": ("since_s", "until_s"),
    "mode_log": ("since_s",),
    "nonfinite_rx": (),
    "set_param": ("name", "value"),
    "get_param": ("name",),
}


def send_control_request(
    port: int, request: dict[str, Any], timeout_s: float = 3.0
) -> dict[str, Any]:
    """Send one request to a running shim's control channel and return its reply."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.settimeout(timeout_s)
        sock.sendto(json.dumps(request).encode(), ("127.0.0.1", port))
        data, _ = sock.recvfrom(65535)
    reply = json.loads(data.decode())
    if not isinstance(reply, dict):
        raise ValueError("bad reply from the autopilot control channel")
    return reply
