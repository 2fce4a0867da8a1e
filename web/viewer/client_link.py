"""The one place that knows how a viser version lets the server learn a tab's page address.

viser opens its websocket on the page URL without the query string and tells the server nothing
about the page, so a link's selection (`?sequence=...`, or viser's own `?websocket=...` with the
selection in the path, see links.py) is read in the browser. viser's public API offers no
"run JavaScript"; its HTML element sets its content as innerHTML, where an image that fails to
load runs its onerror handler. That handler copies `location.search` into a one-off
localStorage key under the prefix viser's client gives the keys of its public
`client.local_storage` API ("viser-user:", the same in viser 1.1.0 and 1.1.1), and the server
reads the key back through that API. tests/test_viewer_links_client.py checks this against the
installed viser in headless Chromium."""

from __future__ import annotations

import time
import uuid
from typing import Any

VISER_LOCAL_STORAGE_PREFIX = "viser-user:"


def _probe_html(key: str) -> str:
    storage_key = VISER_LOCAL_STORAGE_PREFIX + key
    script = f"try{{localStorage.setItem('{storage_key}',window.location.search)}}catch(e){{}}"
    # "data:," is no image: the error handler runs at once and nothing leaves the page.
    return f'<img src="data:," alt="" style="display:none" onerror="{script}">'


def page_query(client: Any, timeout: float = 30.0) -> str:
    """The query string of the page a viser client was opened on ("" when the browser does not
    answer within `timeout`; the user then picks in the panel). A page without a query answers
    "" at once; the timeout only bounds a browser too busy to draw the panel (SwiftShader on a
    loaded machine took over 10 s)."""
    key = f"lidarbench-query-{uuid.uuid4().hex}"
    probe = client.gui.add_html(_probe_html(key), order=1e9)
    try:
        client.flush()
        deadline = time.monotonic() + timeout
        # The image handler runs once the element is drawn: poll until the key is there.
        value = client.local_storage.get_item(key, timeout=timeout)
        while value is None and time.monotonic() < deadline:
            time.sleep(0.05)
            value = client.local_storage.get_item(key, timeout=max(0.1, deadline - time.monotonic()))
        client.local_storage.remove_item(key)
    except (RuntimeError, TimeoutError):
        return ""
    finally:
        try:
            probe.remove()
        except Exception:  # the tab went away meanwhile
            pass
    return value or ""
