"""servod's QoS for the Python clients: latest-value publish-subscribe services (buffer 1,
no history, safe overflow) that admit one publisher (DESIGN.md, "Data flow")."""

import time
from typing import Any


def ipc_node() -> Any:
    """An iceoryx2 IPC node, with iceoryx2's log quiet unless its environment says otherwise."""
    import iceoryx2 as iox2

    iox2.set_log_level_from_env_or(iox2.LogLevel.Error)
    return iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)


def latest_value_service(node: Any, name: str, payload: type, patience_s: float = 5.0) -> Any:
    """Opens or creates the service `name` for the ctypes `payload`, retrying while another
    process creates or cleans it up."""
    import iceoryx2 as iox2

    deadline = time.monotonic() + patience_s
    while True:
        try:
            return (
                node.service_builder(iox2.ServiceName.new(name))
                .publish_subscribe(payload)
                .subscriber_max_buffer_size(1)
                .history_size(0)
                .enable_safe_overflow(True)
                .max_publishers(1)
                .open_or_create()
            )
        except Exception:  # another process may be creating or cleaning it up
            if time.monotonic() > deadline:
                raise
            time.sleep(0.02)


def frame_notifier(node: Any, frames: str, patience_s: float = 5.0) -> Any:
    """A notifier on the event `<frames>/arrived` that servod (with `run.trigger: Frame`)
    waits on: notify it right after publishing a frame."""
    import iceoryx2 as iox2

    deadline = time.monotonic() + patience_s
    while True:
        try:
            service = node.service_builder(iox2.ServiceName.new(frames + "/arrived")).event().open_or_create()
            return service.notifier_builder().create()
        except Exception:  # another process may be creating it
            if time.monotonic() > deadline:
                raise
            time.sleep(0.02)
