"""The demo's report.html in a real browser (headless Chromium through Selenium).

The page must load, every figure must decode to a real image (no broken image, no missing
file), and every caption must name the paper it follows by its authors.  CI installs Debian's
``chromium`` and ``chromium-driver`` (``.ci/run``); elsewhere the test is skipped when they
are missing.
"""

from __future__ import annotations

import os
import shutil

import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
DRIVER = shutil.which("chromedriver")


def _driver():
    if not (CHROMIUM and DRIVER):
        if os.environ.get("CI"):
            pytest.fail("CI needs Debian's chromium and chromium-driver (.ci/run installs them)")
        pytest.skip("headless Chromium or chromedriver not installed")
    webdriver = pytest.importorskip("selenium.webdriver")
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic",
                 "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage"):
        opts.add_argument(flag)
    return webdriver.Chrome(service=Service(DRIVER), options=opts)


@pytest.fixture(scope="module")
def demo_report(tmp_path_factory):
    from hierloc.evaluate.demo import DemoParams, run_demo

    out = tmp_path_factory.mktemp("demo") / "out"
    run_demo(out, DemoParams(world="rooms", workers=1, sweep_stride=12, kidnap_stride=3,
                             kidnap_trials=1, kidnap_teleports=2), echo=lambda s: None)
    return out / "report.html"


def test_demo_report_loads_with_every_figure(demo_report):
    drv = _driver()
    try:
        drv.get(demo_report.as_uri())
        assert drv.execute_script("return document.readyState") == "complete"
        imgs = drv.execute_script(
            "return Array.from(document.images).map(i => "
            "[i.complete, i.naturalWidth, i.naturalHeight, i.alt])")
        caps = drv.execute_script(
            "return Array.from(document.querySelectorAll('figcaption')).map(c => c.textContent)")
        title = drv.title
    finally:
        drv.quit()
    assert title.startswith("hierloc demo")
    # the map, membership, path, Fig. 15-17 and one belief figure at the least
    assert len(imgs) >= 7
    broken = [alt for ok, w, h, alt in imgs if not (ok and w > 0 and h > 0)]
    assert broken == []
    assert len(caps) == len(imgs)
    unnamed = [c for c in caps if "Štivec et al." not in c and "Jogan et al." not in c]
    assert unnamed == []
