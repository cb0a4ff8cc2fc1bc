"""What the page may send: control messages (POST /control, JSON) and frame queries.

Every message is checked here before it reaches the run: a body that is not JSON, a command
that does not exist, a missing or wrong-typed value is refused with :class:`ProtocolError`,
whose text the server sends back (HTTP 400, ``{"ok": false, "error": ...}``) while the run
goes on. Values the run itself must judge (a tunable's range, a collider outside the box)
are checked again by the run, with its own message.

Control messages, one JSON object each, ``{"cmd": NAME, ...}``:

==============  ===================================================  ============================
cmd             fields                                               effect
==============  ===================================================  ============================
``pause``       ``paused``: bool (optional; absent: toggle)           stop / resume stepping
``step``        ``count``: int 1 .. 1000 (optional, default 1)        exactly that many steps, paused
``quit``                                                             end the run (trajectory closed)
``reset``                                                            rebuild the run from its scene
``set``         ``name``: str, ``value``: finite number               a live-tunable parameter
``collider``    ``center``: [x, y, z] finite numbers                  move the collider sphere
``dump_grid``                                                        cell occupancy histogram
==============  ===================================================  ============================

Frame queries (GET /frame?...): ``color`` (one of the colourings the run offers), ``have``
(the serial of the frame the page holds: the reply is 204 while it is current) and, when
playing back a trajectory, ``frame`` (its index).
"""
import json
import math
from urllib.parse import parse_qs

#: the largest control message accepted (bytes): a command is a few dozen
MAX_BODY = 64 * 1024
#: the most steps one ``step`` command may ask for
MAX_STEP_COUNT = 1000

COMMANDS = ("pause", "step", "quit", "reset", "set", "collider", "dump_grid")


class ProtocolError(ValueError):
    """A message the viewer refuses; the text says what was wrong with it."""


class Command:
    """A checked control message: ``name`` (one of :data:`COMMANDS`) and its ``args`` dict."""

    __slots__ = ("name", "args")

    def __init__(self, name, args=None):
        self.name, self.args = name, dict(args or {})

    def __repr__(self):
        return f"Command({self.name!r}, {self.args!r})"

    def __eq__(self, other):
        return isinstance(other, Command) and (self.name, self.args) == (other.name, other.args)


def _number(cmd, key, v):
    # bool is an int in Python; JSON true is not a number here
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ProtocolError(f"'{cmd}': '{key}' must be a finite number, got {json.dumps(v)}")
    return float(v)


def _only(cmd, msg, allowed):
    extra = sorted(set(msg) - {"cmd"} - set(allowed))
    if extra:
        raise ProtocolError(f"'{cmd}': unknown field(s) {extra}" + (f" (allowed: {list(allowed)})" if allowed
                                                                     else " (it takes none)"))


def parse_control(body):
    """The :class:`Command` in ``body`` (bytes or str, a JSON object); raises
    :class:`ProtocolError` naming what is wrong."""
    if isinstance(body, (bytes, bytearray)):
        if len(body) > MAX_BODY:
            raise ProtocolError(f"control message of {len(body)} bytes is too long (at most {MAX_BODY})")
        try:
            body = body.decode("utf-8")
        except UnicodeDecodeError as e:
            raise ProtocolError(f"control message is not UTF-8 ({e.reason} at byte {e.start})") from None
    try:
        msg = json.loads(body)
    except json.JSONDecodeError as e:
        raise ProtocolError(f"control message is not JSON ({e.msg} at line {e.lineno} column {e.colno})") from None
    if not isinstance(msg, dict):
        raise ProtocolError(f"control message must be a JSON object, got {type(msg).__name__}")
    cmd = msg.get("cmd")
    if not isinstance(cmd, str):
        raise ProtocolError("control message has no 'cmd' string (e.g. {\"cmd\": \"pause\"})")
    if cmd not in COMMANDS:
        raise ProtocolError(f"unknown command {cmd!r} (known: {', '.join(COMMANDS)})")
    if cmd == "pause":
        _only(cmd, msg, ("paused",))
        if "paused" in msg and not isinstance(msg["paused"], bool):
            raise ProtocolError(f"'pause': 'paused' must be true or false, got {json.dumps(msg['paused'])}")
        return Command(cmd, {"paused": msg["paused"]} if "paused" in msg else {})
    if cmd == "step":
        _only(cmd, msg, ("count",))
        count = msg.get("count", 1)
        if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= MAX_STEP_COUNT:
            raise ProtocolError(f"'step': 'count' must be a whole number 1 .. {MAX_STEP_COUNT}, "
                                f"got {json.dumps(count)}")
        return Command(cmd, {"count": count})
    if cmd == "set":
        _only(cmd, msg, ("name", "value"))
        name = msg.get("name")
        if not isinstance(name, str) or not name:
            raise ProtocolError("'set': 'name' must be the name of a tunable parameter (a string)")
        if "value" not in msg:
            raise ProtocolError(f"'set': no 'value' for {name!r}")
        return Command(cmd, {"name": name, "value": _number(cmd, "value", msg["value"])})
    if cmd == "collider":
        _only(cmd, msg, ("center",))
        c = msg.get("center")
        if not isinstance(c, list) or len(c) != 3:
            raise ProtocolError(f"'collider': 'center' must be a list of 3 numbers, got {json.dumps(c)}")
        return Command(cmd, {"center": [_number(cmd, "center", x) for x in c]})
    _only(cmd, msg, ())
    return Command(cmd)


def parse_frame_query(query, colorings, n_frames=None):
    """``{"color": str or None, "have": int or None, "frame": int or None}`` from the query
    string of GET /frame. ``colorings``: the colourings the run offers (``color=none`` is
    always allowed); ``n_frames``: a trajectory's frame count (playback), else None."""
    try:
        q = parse_qs(query or "", keep_blank_values=True, strict_parsing=False, max_num_fields=8)
    except ValueError as e:
        raise ProtocolError(f"frame query: {e}") from None
    unknown = sorted(set(q) - {"color", "have", "frame"})
    if unknown:
        raise ProtocolError(f"frame query: unknown parameter(s) {unknown} (allowed: color, have, frame)")
    out = {"color": None, "have": None, "frame": None}
    if "color" in q:
        c = q["color"][-1]
        if c != "none" and c not in colorings:
            raise ProtocolError(f"frame query: color={c!r} is not offered (choose from: none, {', '.join(colorings)})")
        out["color"] = None if c == "none" else c
    for key in ("have", "frame"):
        if key in q:
            try:
                out[key] = int(q[key][-1])
            except ValueError:
                raise ProtocolError(f"frame query: {key}={q[key][-1]!r} is not a whole number") from None
    if out["frame"] is not None:
        if n_frames is None:
            raise ProtocolError("frame query: 'frame' is for playing back a trajectory; this is a live run")
        if not 0 <= out["frame"] < n_frames:
            raise ProtocolError(f"frame query: frame={out['frame']} out of range (the trajectory has {n_frames})")
    return out
