"""Links between the leaderboard and the viewer (pure string work, no heavy imports).

Two link forms open the viewer on a selection:

    http://HOST:PORT/?sequence=Indoor06&submission=3,5&view=Compare        (plain query)
    http://HOST:PORT/?websocket=ws://HOST:PORT/sequence=Indoor06/submission=3,5

viser tells the server nothing about the page a tab was opened on, so the page's query string is
read back from the browser after connecting (client_link.page_query); the second form (viser's own
`?websocket=` parameter) keeps the selection in the websocket URL, which the page's query carries
too. `parse_selection` reads either."""

from __future__ import annotations

from dataclasses import dataclass, field
from urllib.parse import parse_qsl, quote, unquote, urlsplit


@dataclass(frozen=True)
class Selection:
    """What a link asks the viewer to show."""

    sequence: str | None = None
    submissions: tuple[int, ...] = field(default_factory=tuple)
    view: str | None = None


def viewer_link(
    base_url: str, sequence: str | None = None, submissions: tuple[int, ...] | list[int] = (), view: str | None = None
) -> str:
    """The URL the leaderboard puts behind a "view" link. base_url: e.g. http://host:8080."""
    base = base_url.rstrip("/")
    parts = []
    if sequence:
        parts.append(f"sequence={quote(sequence, safe='')}")
    if submissions:
        parts.append("submission=" + ",".join(str(int(s)) for s in submissions))
    if view:
        parts.append(f"view={quote(view, safe='')}")
    if not parts:
        return base + "/"
    scheme, rest = base.split("://", 1) if "://" in base else ("http", base)
    ws_scheme = "wss" if scheme == "https" else "ws"
    return f"{base}/?websocket={ws_scheme}://{rest}/" + "/".join(parts)


def parse_selection(request_path: str) -> Selection:
    """Read a selection from a websocket request path such as `/sequence=X/submission=1,2`
    (a query string `?sequence=X&submission=1` is accepted too)."""
    split = urlsplit(request_path)
    pairs = [tuple(seg.split("=", 1)) for seg in split.path.split("/") if "=" in seg]
    pairs += parse_qsl(split.query)
    values: dict[str, str] = {}
    subs: list[int] = []
    for key, value in pairs:
        key, value = unquote(key).lower(), unquote(value)
        if key == "websocket":  # the second link form, read from the page's query string
            inner = parse_selection(urlsplit(value).path)
            values.update({k: v for k, v in (("sequence", inner.sequence), ("view", inner.view)) if v})
            subs += list(inner.submissions)
        elif key in ("submission", "submissions"):
            subs += [int(v) for v in value.split(",") if v.strip().isdigit()]
        else:
            values[key] = value
    return Selection(values.get("sequence") or None, tuple(dict.fromkeys(subs)), values.get("view") or None)
