"""After a real `lidarbench calibrate` on a twin bag, the Calibration view (headless Chromium, the
scene state on the server side) draws every lidar within 2 cm of its neighbours: the calibration
has no entry of its reference OS0, and the OS0 must come from the published set, not identity
(it was drawn turned 45 degrees)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from conftest import SHORT_TWIN
from headless import chromium
from lidarbench.web.viewer.app import ViewerApp
from lidarbench.web.viewer.data import ViewerSettings
from lidarbench.web.viewer.links import viewer_link
from viewer_support import open_tab, until

pytestmark = [pytest.mark.browser, pytest.mark.slow]
SEQ = "Twin01"


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory, place_twin):
    data = tmp_path_factory.mktemp("calibrated") / "data"
    seq = data / "sequences" / SEQ
    run = place_twin(SHORT_TWIN, seq)
    subprocess.run([sys.executable, "-m", "lidarbench", "calibrate", str(run.bag), "--out", str(seq / "calib")],
                   check=True, capture_output=True)
    app = ViewerApp(ViewerSettings(data_dir=data, port=0))
    with chromium() as browser:
        yield {"app": app, "browser": browser, "seq": seq}
    app.stop()


def test_every_lidar_within_2_cm_of_its_neighbours_after_calibrate(calibrated, tmp_path):
    app = calibrated["app"]
    page, s = open_tab(calibrated, viewer_link(app.url, SEQ, view="Calibration"))
    view = s.views["Calibration"]
    assert s.context.files.calibration is not None and view.kind.value == "calibrated"
    lidars = s.context.source.lidars()
    for moment in (0.5, 2.0):
        s.seek(s.clock.start + moment)
        until(lambda: view._rendered is not None and len(view.neighbours) == 4
              and view._rendered[1] == tuple(s.context.source.nearest_stamp(k, s.clock.t) for k in lidars),
              timeout=60, what=f"calibration clouds at {moment} s")
        for key, r in view.neighbours.items():
            assert r.overlap > 0.3, f"{key} hardly overlaps the others ({r.overlap:.0%})"
            assert r.median_m < 0.02, f"{key} is {r.median_m * 100:.1f} cm from its neighbours at {moment} s"
    # The OS0 (the calibration's reference, absent from calibration.json) is drawn with the published
    # extrinsic: base_link is the OS0 turned 45 degrees about z.
    os0 = s.views["Calibration"].nodes["sensor/OS0"]
    published = s.context.extrinsic_sets["published"]["OS0"]
    assert np.allclose(os0.position, published[:3, 3], atol=1e-6)
    assert "to neighbours" in view.table.content and "OS0" in view.table.content
    page.close()
