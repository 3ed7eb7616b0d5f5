"""report.html in a real headless Chromium, offline: the verdict panel leads, the 3-D view
draws with its axes in metres and its final-pose cones sized from the scene, every figure
decodes under a heading in words, and the page asks nothing of the network.

The browser is Debian's ``chromium`` (``apt-get install -y chromium``; ``.ci/run`` installs
it when it is missing), driven by Playwright through its executable path: no step downloads
a browser build (never ``playwright install``). ``COVPLAN_CHROMIUM`` names another binary.
A machine without it fails here with one line saying how to install it."""

from __future__ import annotations

import io
import os
import shutil
import sys
from pathlib import Path

import matplotlib.image as mpimg
import pytest
import yaml
from typer.testing import CliRunner

from covplan.cli import app
from covplan.report.page import FIGURE_TITLES

HERE = Path(__file__).resolve().parent
SMALL = HERE / "data" / "small"
CHROMIUM = os.environ.get("COVPLAN_CHROMIUM", "/usr/bin/chromium")
# generous for a loaded 2-core machine (software WebGL); a few seconds when idle
TIMEOUT_MS = 300_000


def _chromium() -> str:
    if not (Path(CHROMIUM).is_file() and os.access(CHROMIUM, os.X_OK)):
        pytest.fail(f"no Chromium at {CHROMIUM}: install Debian's with `apt-get install -y "
                    "chromium` (as .ci/run does), or set COVPLAN_CHROMIUM to its path",
                    pytrace=False)
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        pytest.fail("playwright is missing: pip install -e '.[test]' (never `playwright "
                    "install`: the test drives the system Chromium)", pytrace=False)
    return CHROMIUM


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """One report of the small bundled result (plan, smoothed and a synthetic flight)."""
    d = tmp_path_factory.mktemp("browser")
    shutil.copytree(SMALL, d / "small")
    out = d / "report"
    r = CliRunner().invoke(app, ["report", str(d / "small" / "flight"), "-m",
                                 str(HERE / "data" / "small.yaml"), "-o", str(out)])
    assert r.exit_code == 0, r.output
    return out


def test_report_html_in_headless_chromium(report):
    exe = _chromium()
    from playwright.sync_api import sync_playwright

    doc = yaml.safe_load((report / "audit.yaml").read_text())
    figures = sorted(p.stem for p in report.glob("*.png"))
    assert figures == sorted(["footprint", "snapshots", "coverage", "trajectories",
                              "flight_coverage"])
    errors: list[str] = []
    asked: list[str] = []
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=exe, args=["--no-sandbox"])
        try:
            ctx = browser.new_context(viewport={"width": 1400, "height": 1000},
                                      offline=True)
            page = ctx.new_page()
            page.set_default_timeout(TIMEOUT_MS)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("request", lambda q: asked.append(q.url) if not q.url.startswith(
                ("file:", "data:", "blob:", "about:")) else None)
            page.goto((report / "report.html").as_uri(), wait_until="commit")
            page.wait_for_function("document.readyState === 'complete'")
            page.wait_for_function(
                "() => { const g = document.getElementById('covplan-3d');"
                " return g && g._fullLayout && g._fullLayout.scene"
                " && g.querySelector('canvas') !== null; }")
            page.wait_for_timeout(500)  # the WebGL frame after the layout

            # -- the verdict panel leads, as audit.yaml words it
            cards = page.eval_on_selector_all("#verdicts .verdict", """els => els.map(e => ({
                key: e.dataset.verdict, level: e.dataset.level,
                summary: e.querySelector('.summary').textContent,
                thresholds: e.querySelector('.thresholds').textContent,
                bg: getComputedStyle(e).backgroundColor,
                top: e.getBoundingClientRect().top}))""")
            assert [c["key"] for c in cards] == ["certificate", "safety", "tracking", "seen"]
            want = {v["what"]: v for v in doc["verdicts"]}
            for c in cards:
                assert c["summary"] == want[c["key"]]["summary"]
                assert c["level"] == want[c["key"]]["verdict"]
                assert c["thresholds"] == want[c["key"]]["thresholds"]
            # the small result: certified, safe, uav2 lagging 0.8 s, 7 landmarks facing away
            assert [c["level"] for c in cards] == ["green", "green", "amber", "amber"]
            colours = {"green": "rgb(218, 251, 225)", "amber": "rgb(255, 248, 197)"}
            assert all(c["bg"] == colours[c["level"]] for c in cards)
            first_figure = page.eval_on_selector("section.figure",
                                                 "e => e.getBoundingClientRect().top")
            view3d = page.eval_on_selector("#view3d", "e => e.getBoundingClientRect().top")
            assert max(c["top"] for c in cards) < min(first_figure, view3d)
            assert "uav2" in cards[2]["summary"] and "% of D" in cards[2]["summary"]
            note = page.inner_text("#how-to-read")
            assert "negative" in note and "D (m)" in note
            body = page.inner_text("body")
            assert "False" not in body and "['" not in body and "flight_coverage\n" not in body

            # -- the 3-D view: axes in metres, a cone per agent sized from the scene
            scene = page.evaluate("""() => { const s = document.getElementById('covplan-3d')
                ._fullLayout.scene; return [s.xaxis.title.text, s.yaxis.title.text,
                s.zaxis.title.text]; }""")
            assert scene == ["x (m)", "y (m)", "z (m)"]
            cones = page.evaluate("""() => document.getElementById('covplan-3d')._fullData
                .filter(t => t.type === 'cone').map(t => ({name: t.name, mode: t.sizemode,
                n: Math.hypot(t.u[0], t.v[0], t.w[0])}))""")
            assert [c["name"] for c in cones] == ["uav1 final pose", "uav2 final pose"]
            from covplan.plan.folder import read_plan
            from covplan.report.report import CONE_SHARE, Inputs, scene_extent

            extent = scene_extent(Inputs(read_plan(report.parent / "small" / "plan")))
            for c in cones:
                assert c["mode"] == "raw" and abs(c["n"] - CONE_SHARE * extent) < 1e-6 * extent
            shot = mpimg.imread(io.BytesIO(page.locator("#covplan-3d").screenshot()))
            drawn = (shot[..., :3] < 0.9).any(axis=2).mean()
            assert drawn > 0.01, f"the 3-D view looks blank ({drawn:.2%} drawn)"

            # -- every figure decodes, under a heading in words
            figs = page.eval_on_selector_all("section.figure", """els => els.map(e => ({
                name: e.dataset.figure, h: e.querySelector('h2').textContent,
                ok: e.querySelector('img').complete,
                w: e.querySelector('img').naturalWidth,
                h2: e.querySelector('img').naturalHeight}))""")
            assert sorted(f["name"] for f in figs) == figures
            for f in figs:
                assert f["h"] == FIGURE_TITLES[f["name"]][0] and "_" not in f["h"]
                assert f["ok"] and f["w"] >= 300 and f["h2"] >= 300, f
        finally:
            browser.close()
    assert not errors, errors
    assert not asked, f"report.html asked the network for {asked[:3]}"


def test_missing_chromium_fails_with_the_install_line(monkeypatch, tmp_path):
    """No silent skip: without the browser the test fails, one line naming the apt-get
    command."""
    monkeypatch.setattr(sys.modules[__name__], "CHROMIUM", str(tmp_path / "no-chromium"))
    with pytest.raises(pytest.fail.Exception) as exc:
        _chromium()
    msg = str(exc.value)
    assert "\n" not in msg and "apt-get install -y chromium" in msg
