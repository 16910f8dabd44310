"""pymavlink, speaking MAVLink 2 (extension fields: LANDING_TARGET's position, COMMAND_ACK's
target), and the one way the side links (LANDING_TARGET, ground-station commands, traffic)
reach the autopilot. pymavlink picks the protocol version when first imported, from MAVLINK20.

A side link either has a pymavlink URL of its own, or goes through MAVSDK's own connection
(MAVSDK's mavlink_direct plugin). The latter is LANDING_TARGET's default: PX4 answers only the
first client on each UDP port, so a second client "beside" MAVSDK's hears nothing from it. It
carries only the autopilot's messages (MAVSDK hands another system's, a ground station's or an
observer node's, to another System), so ground-station commands and traffic need a URL."""

from __future__ import annotations

import json
import logging
import os
import queue
import threading
import time

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from ..errors import LinkError  # noqa: E402

mavlink = mavutil.mavlink
log = logging.getLogger(__name__)

__all__ = ["BackgroundLink", "DirectConnection", "mavlink", "mavutil", "open_side_connection"]

RECEIVE_QUEUE = 1000


class DirectConnection:
    """The part of pymavlink's connection interface that the side links use (`mav.*_send`,
    `recv_match`, `close`), carried by MAVSDK's connection: messages out through mavlink_direct's
    send_message, messages in through its subscriptions. MAVSDK heartbeats for the companion
    already, so heartbeats written here are dropped."""

    def __init__(self, plugin, receive: tuple[str, ...], source_component: int):
        self._plugin = plugin
        self._inbox: queue.Queue = queue.Queue(RECEIVE_QUEUE)
        self._parser = mavlink.MAVLink(None)
        self._parser.robust_parsing = True
        self.mav = mavlink.MAVLink(self, srcSystem=1, srcComponent=source_component)
        self._handles = [plugin.subscribe_message(name, self._on_message) for name in receive]
        self._lock = threading.Lock()
        self.closed = False

    # pymavlink's MAVLink object writes each packed message here
    def write(self, buf: bytes) -> None:
        if self.closed:
            return
        for msg in self._parser.parse_buffer(bytes(buf)) or []:
            name = msg.get_type()
            if name == "HEARTBEAT":
                continue
            fields = {k: _jsonable(v) for k, v in msg.to_dict().items() if k != "mavpackettype"}
            out = self._message_type(name=name, fields=fields,
                                     target_system=int(fields.get("target_system", 0)),
                                     target_component=int(fields.get("target_component", 0)))
            with self._lock:
                self._plugin.send_message(out)

    def _message_type(self, name: str, fields: dict, target_system: int, target_component: int):
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        return MavlinkMessage(message_name=name, system_id=0, component_id=0, target_system_id=target_system,
                              target_component_id=target_component, fields_json=json.dumps(fields))

    def _on_message(self, message, _user_data=None) -> None:
        msg = _pymavlink_message(message)
        if msg is None:
            return
        try:
            self._inbox.put_nowait(msg)
        except queue.Full:  # nobody reads: keep the newest
            try:
                self._inbox.get_nowait()
                self._inbox.put_nowait(msg)
            except queue.Empty:
                pass

    def recv_match(self, type=None, blocking: bool = False, timeout: float | None = None):
        wanted = {type} if isinstance(type, str) else set(type) if type is not None else None
        deadline = time.monotonic() + (timeout if timeout is not None else (1e9 if blocking else 0.0))
        while True:
            left = deadline - time.monotonic()
            try:
                msg = self._inbox.get(timeout=max(left, 0.0)) if blocking and left > 0 else self._inbox.get_nowait()
            except queue.Empty:
                return None
            if wanted is None or msg.get_type() in wanted:
                return msg

    def close(self) -> None:
        self.closed = True
        for handle in self._handles:
            try:
                self._plugin.unsubscribe_message(handle)
            except Exception:
                pass
        self._handles = []
        try:
            self._plugin.destroy()
        except Exception:
            pass


def _jsonable(v):
    if isinstance(v, (bytes, bytearray)):
        return v.decode(errors="replace").rstrip("\x00")
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    return v


def _pymavlink_message(message):
    """A pymavlink message object from mavlink_direct's JSON one, header included."""
    name = message.message_name
    msg_id = getattr(mavlink, f"MAVLINK_MSG_ID_{name}", None)
    cls = mavlink.mavlink_map.get(msg_id) if msg_id is not None else None
    if cls is None:
        return None
    try:
        fields = json.loads(message.fields_json)
        args = []
        for fname, ftype in zip(cls.fieldnames, cls.fieldtypes):
            value = fields.get(fname, 0)
            if ftype == "char" and isinstance(value, str):
                value = value.encode()
            args.append(value)
        msg = cls(*args)
    except Exception:  # a message we cannot read is one we did not get
        log.debug("mavlink_direct message %s not understood", name)
        return None
    msg._header = mavlink.MAVLink_header(msg_id, 0, 0, 0, 0, message.system_id, message.component_id)
    return msg


def open_side_connection(url: str | None, link, component_id: int, what: str, receive: tuple[str, ...] = (),
                         system_id: int = 1):
    """A side link's connection: a pymavlink one for `url` (as system `system_id`), or, without
    one, MAVSDK's own connection (`link`, the MavsdkLink) carrying the messages named in
    `receive` in."""
    if url is None:
        if link is None or not hasattr(link, "direct_connection"):
            raise LinkError(f"the {what} link needs a URL of its own here")
        return link.direct_connection(receive, component_id)
    try:
        return mavutil.mavlink_connection(url, source_system=system_id, source_component=component_id)
    except Exception as exc:
        raise LinkError(f"cannot open the {what} connection '{url}': {exc}") from None


class BackgroundLink:
    """A side link served by a thread of its own: subclasses set `conn`, `_stop` and `_thread`;
    close() stops the thread, then the connection."""

    conn = None
    _thread = None

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self.conn is not None:
            self.conn.close()
