"""The dashboard in a real headless Chromium (Debian's package, driven by Playwright) against the real
API server process, on a SQLite database filled through the service's own write path.

The stored results are real metrics of invented estimates: each run's trajectory is its sequence's
ground truth with a known drift, evaluated by lo_core.metrics, so every number a page shows can be
recomputed here.
"""

from __future__ import annotations

import os
import shutil
import time
from datetime import timezone

import numpy as np
import pytest
from playwright.sync_api import Page, sync_playwright

from lo_core.catalogue import open_sequence
from lo_core.metrics import evaluate_metrics, percent_change
from lo_core.types import Trajectory
from service import crud
from service.ablation import expand, parse_spec
from service.core.db import session_factory, upgrade
from service.core.security import create_token
from service.jobs import pack_arrays
from service.models import Experiment, ExperimentRun, Run
from service.palette import PAPER_COLOURS
from service.web.figures import symlog
from service.web.routes import TOKEN_COOKIE
from tests.service_processes import api_server, service_env

SEQS = ["synthetic_short/campus_handheld_os1_64", "synthetic_short/campus_atv_os1_128",
        "synthetic_short/forest_trail_atv_vlp16"]
#: each sequence's Table I colour: the twins of Newer College 2020, Multi-Campus and Botanic Garden
SEQ_COLOURS = {SEQS[0]: PAPER_COLOURS[0], SEQS[1]: PAPER_COLOURS[4], SEQS[2]: PAPER_COLOURS[6]}
POSES = 150  # 15 s of scans: RTE exists for windows up to 10 s
ABLATION = {"name": "dewarping", "sequences": SEQS, "scans": POSES, "metrics": ["rte_trans_m@10s", "ate_trans_m"],
            "grid": {"dewarp.method": ["none", "constant_velocity", "imu"]}, "baseline": {"dewarp.method": "none"}}
KISS = {"name": "kiss-icp", "sequences": SEQS, "scans": POSES, "pipeline": "kiss_icp"}
LIVE = {"name": "live", "sequences": [SEQS[0]], "scans": POSES, "base": {"registration": {"robust": "huber"}},
        "grid": {"dewarp.method": ["none", "imu"]}, "baseline": {"dewarp.method": "none"}}
EMPTY = {"name": "empty", "sequences": [SEQS[0]]}
#: drift of each run's estimate, per (pipeline, dewarp) and sequence; imu on the forest trail diverges (symlog axis)
DRIFT = {("lo_core", "none"): [1.0, 2.0, 0.5], ("lo_core", "constant_velocity"): [0.6, 2.6, None],
         ("lo_core", "imu"): [0.3, 1.0, 15.0], ("kiss_icp", "none"): [0.45, 1.5, 0.8]}
FAILURE = "RuntimeError: registration diverged at scan 3"
PLOTTED = 5  # two compared variants on three sequences, less the failed one


def drifting(ground_truth: Trajectory, drift: float) -> Trajectory:
    """Ground truth plus a forward drift and a slow yaw error growing with time, both scaled by ``drift``."""
    poses = ground_truth.poses[:POSES].copy()
    k = np.arange(len(poses))
    poses[:, :3, 3] += drift * 0.002 * k[:, None] * np.array([1.0, 0.5, 0.1])
    yaw = drift * 2e-4 * k
    c, s = np.cos(yaw), np.sin(yaw)
    spin = np.tile(np.eye(3), (len(k), 1, 1))
    spin[:, 0, 0], spin[:, 0, 1], spin[:, 1, 0], spin[:, 1, 1] = c, -s, s, c
    poses[:, :3, :3] = poses[:, :3, :3] @ spin
    return Trajectory(ground_truth.stamps_ns[:POSES].copy(), poses)


def result_of(estimate: Trajectory, ground_truth: Trajectory) -> dict:
    n = len(estimate)
    rng = np.random.default_rng(n)
    scans = {"stamp_ns": estimate.stamps_ns, "ok": np.arange(n) != 7, "iterations": rng.integers(3, 12, n),
             "condition": rng.uniform(1, 50, n), "ms": rng.uniform(5, 30, n),
             "correspondences_planar": rng.integers(800, 1500, n), "correspondences_edge": rng.integers(50, 200, n)}
    return {"metrics": evaluate_metrics(estimate, ground_truth), "header": {"status": "ok"},
            "trajectory": pack_arrays(stamps_ns=estimate.stamps_ns, poses=estimate.poses[:, :3, :].reshape(-1, 12)),
            "scan_table": pack_arrays(**scans), "scans": n, "failed_scans": 1, "seconds": 0.02 * n,
            "scan_median_ms": 17.0}


def submit(sessions, spec: dict) -> int:
    parsed = parse_spec(spec)
    with sessions() as s:
        return crud.submit_experiment(s, parsed, expand(parsed, 100)).experiment.id


def finish(sessions, run_id: int, result: dict | None) -> None:
    with sessions() as s:
        assert crud.claim_run(s, run_id, "test") is not None
        if result is None:
            crud.fail_run(s, run_id, "test", FAILURE)
        else:
            assert crud.complete_run(s, run_id, "test", result)


def experiment_runs(sessions, experiment_id: int) -> list[Run]:
    with sessions() as s:
        return s.query(Run).join(ExperimentRun, ExperimentRun.run_id == Run.id).filter(ExperimentRun.experiment_id == experiment_id).all()


@pytest.fixture(scope="module")
def stored(tmp_path_factory):
    """The database: a finished ablation with one failure, kiss-icp, a live experiment, an empty one."""
    tmp = tmp_path_factory.mktemp("dashboard")
    url = f"sqlite:///{tmp / 'lobench.db'}"
    upgrade(url)
    sessions = session_factory(url)
    truths = {name: open_sequence(name).ground_truth() for name in SEQS}
    ids = {"ablation": submit(sessions, ABLATION), "kiss": submit(sessions, KISS), "live": submit(sessions, LIVE)}
    metrics = {}
    for experiment in ("ablation", "kiss"):
        for run in experiment_runs(sessions, ids[experiment]):
            dewarp = run.params.get("dewarp", {}).get("method", "none") if run.pipeline == "lo_core" else "none"
            drift = DRIFT[(run.pipeline, dewarp)][SEQS.index(run.sequence)]
            result = None if drift is None else result_of(drifting(truths[run.sequence], drift), truths[run.sequence])
            finish(sessions, run.id, result)
            metrics[(run.pipeline, dewarp, run.sequence)] = result and result["metrics"]
    live = experiment_runs(sessions, ids["live"])
    with sessions() as s:
        assert crud.claim_run(s, live[0].id, "test") is not None  # one running, one queued
        ids["empty"] = Experiment(name="empty", spec=parse_spec(EMPTY).model_dump(mode="json"))
        s.add(ids["empty"])
        s.commit()
        ids["empty"] = ids["empty"].id
        _, token = create_token(s, "dashboard")
    return {"url": url, "sessions": sessions, "ids": ids, "metrics": metrics, "truths": truths, "tmp": tmp,
            "live": [r.id for r in live], "token": token}


@pytest.fixture(scope="module")
def server(stored):
    """The API server; reads need a token, so every page below also proves the token reaches it."""
    env = service_env(stored["url"], os.environ["LOBENCH_BROKER_URL"], stored["tmp"] / "cache",
                      LOBENCH_READ_TOKEN_REQUIRED="true")
    with api_server(env, stored["tmp"] / "api.log") as base:
        yield base


@pytest.fixture(scope="module")
def browser():
    executable = shutil.which("chromium")
    assert executable, "Debian's chromium is not installed (scripts/install.sh test installs it)"
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=executable, headless=True)
        yield browser
        browser.close()


@pytest.fixture(scope="module")
def signed_in(browser, server, stored):
    """One browser context holding the token cookie, shared so Plotly's script is fetched and compiled once."""
    context = browser.new_context()
    context.add_cookies([{"name": TOKEN_COOKIE, "value": stored["token"], "url": server}])
    yield context
    context.close()


class Watched:
    """A page whose every request, console error and uncaught exception is recorded."""

    def __init__(self, context, base: str):
        self.base = base
        self.page: Page = context.new_page()
        self.requests: list[str] = []
        self.errors: list[str] = []
        self.page.on("request", lambda r: self.requests.append(r.url))
        self.page.on("console", lambda m: m.type == "error" and self.errors.append(m.text))
        self.page.on("pageerror", lambda e: self.errors.append(str(e)))
        self.page.on("requestfailed", lambda r: self.errors.append(f"{r.url}: {r.failure}"))

    def open(self, path: str):
        response = self.page.goto(self.base + path)
        assert response is not None and response.status == 200, (path, response and response.status)
        return response

    def assert_clean(self):
        assert self.errors == []
        outside = [u for u in self.requests if not u.startswith(self.base + "/")]
        assert self.requests and outside == []


@pytest.fixture
def watched(signed_in, server):
    page = Watched(signed_in, server)
    yield page
    page.page.close()


def chart_data(page: Page, chart: str) -> list[dict]:
    page.wait_for_selector(f"#chart-{chart}.js-plotly-plot")
    return page.evaluate(f"""() => document.getElementById('chart-{chart}').data.map(t => ({{
        name: t.name, x: Array.from(t.x), y: Array.from(t.y), meta: t.meta || null,
        colour: t.marker ? t.marker.color : null, customdata: t.customdata || null}}))""")


def test_experiment_page_draws_one_dot_per_compared_sequence(stored, watched):
    watched.open(f"/experiments/{stored['ids']['ablation']}")
    traces = [t for t in chart_data(watched.page, "ablation") if t["meta"] == {"kind": "sequence"}]
    assert sum(len(t["x"]) for t in traces) == PLOTTED

    # each dot is where the percent change of its run against the baseline puts it, in the paper's colour
    metrics = stored["metrics"]
    for trace in traces:
        for y, (sequence, _variant, change, *_rest) in zip(trace["y"], trace["customdata"]):
            assert trace["colour"] == SEQ_COLOURS[sequence]
            dewarp = _variant.split("=", 1)[1]
            expected = percent_change(metrics[("lo_core", dewarp, sequence)]["rte_trans_m@10s"],
                                      metrics[("lo_core", "none", sequence)]["rte_trans_m@10s"])
            assert change == pytest.approx(expected)
            assert y == pytest.approx(float(symlog(expected)))
    assert max(t for trace in traces for t in trace["y"]) > 100  # the diverged run sits on the log part
    assert chart_data(watched.page, "medians")

    page = watched.page
    assert page.locator("table.runs tbody tr").count() == 9
    assert FAILURE in page.locator("ul.failures").inner_text()
    # the metric menu offers what some run of it has a value of, never a window longer than every run
    offered = page.locator("select[name=metric] option").all_inner_texts()
    valued = {name for (pipeline, _, _), result in metrics.items() if result and pipeline == "lo_core"
              for name, value in result.items() if value is not None and np.isfinite(value)}
    assert set(offered) == valued and offered[:2] == ABLATION["metrics"]
    page.select_option("select[name=metric]", "ate_trans_m")
    page.wait_for_url("**metric=ate_trans_m")
    title = page.evaluate("() => document.getElementById('chart-ablation').layout.title")
    assert title["text"] == "Change in ATE, translation, per sequence" and "ate_trans_m" in title["subtitle"]["text"]
    watched.assert_clean()


def test_the_leaderboard_opens_on_a_metric_its_runs_have():
    from service.web.routes import DEFAULT_METRIC, _default_metric

    assert _default_metric(["ate_trans_m", "rte_trans_m@10s", "rte_rot_deg@10s"]) == DEFAULT_METRIC
    assert _default_metric(["ate_trans_m", "rte_rot_deg@5s", "rte_trans_m@5s"]) == "rte_trans_m@5s"  # the quickstart's
    assert _default_metric(["ate_rot_deg", "ate_trans_m"]) == "ate_trans_m"
    assert _default_metric([]) == DEFAULT_METRIC  # nothing finished: the page says so


def test_leaderboard_sorts_by_a_clicked_column_and_filters_by_dataset(watched):
    watched.open("/leaderboard")
    page = watched.page

    def labels():
        return page.locator("table.leaderboard tbody tr td:nth-child(2)").all_inner_texts()

    ranked = labels()
    assert "kiss_icp (defaults)" in ranked and len(ranked) >= 4
    # 150 scans are each short twin's whole sequence: one board, so no menu of boards
    assert "Runs of whole sequences only" in page.inner_text("p.caption")
    assert page.locator("select[name=scans]").count() == 0
    assert ranked != sorted(ranked, key=str.lower)  # so sorting by name is a change the test can see
    page.click("th:has-text('configuration')")
    assert labels() == sorted(ranked, key=str.lower)
    page.click("th:has-text('configuration')")
    assert labels() == sorted(ranked, key=str.lower, reverse=True)

    # the forest trail's twin (of Botanic Garden): the dataset the failed constant-velocity runs lack
    page.click("th[data-dataset='botanic_garden twin']")
    means = page.evaluate("""() => {
        const column = [...document.querySelectorAll('table.leaderboard thead th')]
            .findIndex(h => h.dataset.dataset === 'botanic_garden twin');
        return [...document.querySelectorAll('table.leaderboard tbody tr')].map(row => {
            const value = row.children[column].dataset.value;
            return value === '' ? null : Number(value);
        });
    }""")
    present = [m for m in means if m is not None]
    assert len(present) < len(means) and present == sorted(present)
    assert means[: len(present)] == present  # configurations without a value come last

    page.select_option("select[name=dataset]", "botanic_garden twin")
    page.wait_for_url("**dataset=botanic_garden*twin**")
    assert page.locator("th[data-dataset]").evaluate_all("hs => hs.map(h => h.dataset.dataset)") == ["botanic_garden twin"]
    assert len(labels()) == 3  # none, imu and kiss-icp finished on the forest trail
    watched.assert_clean()


def test_run_page_shows_trajectory_errors_windows_and_scans(stored, watched):
    runs = {(r.params.get("dewarp", {}).get("method"), r.sequence): r
            for r in experiment_runs(stored["sessions"], stored["ids"]["ablation"])}
    run = runs[("imu", SEQS[0])]
    watched.open(f"/runs/{run.id}")
    page = watched.page
    page.wait_for_selector("#chart-scans.js-plotly-plot")
    assert page.locator(".js-plotly-plot").count() == 4

    trajectory = {t["name"]: t for t in chart_data(page, "trajectory")}
    assert len(trajectory["estimate"]["x"]) == POSES
    gt = stored["truths"][SEQS[0]].positions[:POSES]
    assert trajectory["ground truth"]["x"] == pytest.approx(gt[:, 0].tolist())
    assert trajectory["estimate"]["x"][0] == pytest.approx(gt[0, 0])  # first poses aligned

    windows = chart_data(page, "windows")[0]
    stored_metrics = stored["metrics"][("lo_core", "imu", SEQS[0])]
    assert windows["x"] == [1, 2, 5, 10]  # 15 s of data: longer windows have no value
    assert windows["y"] == pytest.approx([stored_metrics[f"rte_trans_m@{w}s"] for w in (1, 2, 5, 10)])
    errors = {t["name"]: t for t in chart_data(page, "errors")}
    assert len(errors["translation (m)"]["y"]) == POSES and errors["translation (m)"]["y"][0] == pytest.approx(0)
    scans = {t["name"]: t for t in chart_data(page, "scans")}
    assert {"iterations", "planar", "edge", "ms", "failed scan"} <= set(scans)
    assert len(scans["failed scan"]["x"]) == 1

    started = run.started_at.astimezone(timezone.utc) if run.started_at.tzinfo else run.started_at
    assert f"{started:%Y-%m-%d %H:%M} UTC" in page.locator("main").inner_text()  # times say their zone

    failed = runs[("constant_velocity", SEQS[2])]
    watched.open(f"/runs/{failed.id}")
    assert FAILURE in page.locator("[data-degraded=failed]").inner_text()
    assert page.locator(".js-plotly-plot").count() == 0
    watched.assert_clean()


def test_a_page_without_a_token_explains_itself_and_a_query_token_becomes_a_cookie(stored, browser, server):
    context = browser.new_context()
    page = context.new_page()
    denied = page.goto(f"{server}/leaderboard?metric=ate_trans_m")
    assert denied.status == 401 and "lobench token create" in page.inner_text("main")
    assert page.goto(f"{server}/leaderboard?metric=ate_trans_m&token=wrong").status == 401
    page.goto(f"{server}/leaderboard?metric=ate_trans_m&token={stored['token']}")
    assert page.url == f"{server}/leaderboard?metric=ate_trans_m"  # the token left the address
    assert page.locator("table.leaderboard tbody tr").count() >= 4
    assert page.goto(f"{server}/").status == 200  # by the cookie
    assert page.locator("tr[data-experiment]").count() == 4
    context.close()


def test_unfinished_pages_say_so_and_refresh_until_done(stored, watched):
    ids = stored["ids"]
    watched.open(f"/experiments/{ids['empty']}")
    assert watched.page.locator("[data-degraded=empty]").is_visible()
    watched.open(f"/experiments/{ids['live']}")
    notice = watched.page.locator("[data-degraded=running]").inner_text()
    assert "0 of 2 runs are done" in notice and "1 running, 1 queued" in notice
    watched.open(f"/runs/{stored['live'][1]}")
    assert "No results yet: the run is queued" in watched.page.inner_text("[data-degraded=no-results]")

    watched.open("/?refresh=1")
    page = watched.page
    row = page.locator(f"tr[data-experiment='{ids['live']}']")
    assert row.locator("[data-state=running]").inner_text() == "1 running"
    assert row.locator("[data-state=queued]").inner_text() == "1 queued"
    assert page.locator(f"tr[data-experiment='{ids['ablation']}'] [data-state=failed]").inner_text() == "1 failed"
    assert page.get_attribute("#experiments", "data-refresh-s") == "1"

    truth = stored["truths"][SEQS[0]]
    finish_running = stored["live"][0]
    with stored["sessions"]() as s:
        assert crud.complete_run(s, finish_running, "test", result_of(drifting(truth, 1.0), truth))
    finish(stored["sessions"], stored["live"][1], result_of(drifting(truth, 0.5), truth))
    row.locator("[data-state=done]", has_text="2 done").wait_for(timeout=10_000)  # updated in place
    assert page.get_attribute("#experiments", "data-refresh-s") is None

    def refreshes():
        return sum(u == f"{watched.base}/?refresh=1" for u in watched.requests)

    settled = refreshes()
    assert settled >= 2  # the page itself, then at least one refresh
    time.sleep(2.5)
    assert refreshes() == settled  # nothing unfinished: no more refreshes

    watched.open(f"/experiments/{ids['live']}")
    traces = [t for t in chart_data(page, "ablation") if t["meta"] == {"kind": "sequence"}]
    assert sum(len(t["x"]) for t in traces) == 1
    watched.assert_clean()


def test_the_api_page_renders_offline_from_its_own_assets(watched):
    """Swagger UI's scripts and styles come from the server, not a CDN (none is reachable offline)."""
    watched.open("/docs")
    watched.page.wait_for_selector(".opblock-summary-path", timeout=30_000)
    paths = watched.page.locator(".opblock-summary-path").all_inner_texts()
    assert "/api/v1/experiments" in [p.replace("\u200b", "") for p in paths]
    assert "/api/v1/pipelines" in [p.replace("\u200b", "") for p in paths]
    watched.assert_clean()


def test_the_scan_figure_leaves_out_what_a_pipeline_does_not_report():
    """kiss-icp's run pages showed a flat 0 iterations plot and an empty correspondences panel."""
    from service.web.figures import scan_figure

    n = 5
    base = {"stamp_ns": np.arange(n) * 100_000_000, "ok": np.array([True, True, False, True, True]),
            "ms": np.full(n, 20.0), "iterations": np.zeros(n, dtype=np.int32)}
    kiss = scan_figure(base)
    assert [t.name for t in kiss.data] == ["ms", "failed scan"]
    assert kiss.layout.yaxis.title.text == "ms per scan" and "yaxis2" not in kiss.layout.to_plotly_json()
    assert list(kiss.layout.yaxis.domain) == [0.0, 1.0]
    lo_core = scan_figure({**base, "iterations": np.array([3, 4, 0, 5, 2]),
                           "correspondences_planar": np.full(n, 500), "correspondences_edge": np.zeros(n)})
    assert [t.name for t in lo_core.data] == ["ms", "iterations", "planar", "failed scan"]
    assert [lo_core.layout[k].title.text for k in ("yaxis", "yaxis2", "yaxis3")] == [
        "ms per scan", "correspondences", "iterations"]
    assert lo_core.data[-1].yaxis == "y3" and lo_core.data[-1].y == (0,)  # the failure marked on iterations


#: a desktop window and a phone (an iPhone 12-15's CSS width)
WIDTHS = {"desktop": 1400, "phone": 390}


def _chart_reading(page: Page, chart: str) -> dict:
    """What a reader sees of a drawn chart: tick labels, titles, zero lines and where the legend sits."""
    page.wait_for_selector(f"#chart-{chart}.js-plotly-plot .legend")
    return page.evaluate(f"""() => {{
        const root = document.getElementById('chart-{chart}');
        const box = e => {{ const r = e.getBoundingClientRect(); return [r.left, r.top, r.right, r.bottom]; }};
        // a title wrapped over lines (on a phone) is one tspan per line
        const text = e => e.querySelectorAll('tspan.line').length
            ? [...e.querySelectorAll('tspan.line')].map(t => t.textContent).join(' ') : e.textContent;
        const texts = sel => [...root.querySelectorAll(sel)].map(text);
        return {{yticks: texts('.ytick text'), xtitle: texts('.xtitle'), ytitle: texts('.ytitle'),
                 title: texts('.gtitle'), subtitle: texts('.gtitle-subtitle'),
                 xzero: root.querySelectorAll('.xzl').length, yzero: root.querySelectorAll('.yzl').length,
                 legend: box(root.querySelector('.legend')), plot: box(root.querySelector('.nsewdrag')),
                 chart: box(root)}};
    }}""")


@pytest.mark.parametrize("width", list(WIDTHS.values()), ids=list(WIDTHS))
def test_experiment_figures_can_be_read_at_desktop_and_phone_width(stored, signed_in, server, width):
    """Issue 17's figure defects, checked where a reader meets them: past +100 % the axis is labelled, titles
    say the metric in words and that lower is better, the x axis has a title and no zero line through its
    first column, a legend below the plot even for one dataset; nothing on the page runs off the side.
    With LOBENCH_SCREENSHOTS=DIR the pages are also saved there to look at."""
    # and an experiment of one dataset, whose one legend entry Plotly would leave out
    one = dict(ABLATION, name=f"one dataset {width}", sequences=[SEQS[0]])
    experiments = {"ablation": stored["ids"]["ablation"], "one": submit(stored["sessions"], one)}
    truth = stored["truths"][SEQS[0]]
    for run in experiment_runs(stored["sessions"], experiments["one"]):
        if run.state == "queued":
            dewarp = run.params["dewarp"]["method"]
            finish(stored["sessions"], run.id,
                   result_of(drifting(truth, DRIFT[("lo_core", dewarp)][0]), truth))
    context = signed_in.browser.new_context(viewport={"width": width, "height": 900})
    context.add_cookies([{"name": TOKEN_COOKIE, "value": stored["token"], "url": server}])
    page = context.new_page()
    try:
        for name, experiment_id in experiments.items():
            response = page.goto(f"{server}/experiments/{experiment_id}")
            assert response is not None and response.status == 200
            for chart in ("ablation", "medians"):
                seen = _chart_reading(page, chart)
                labelled = [float(t.rstrip("%").replace("\u2212", "-")) for t in seen["yticks"]]
                assert seen["title"][0].startswith(("Change in RTE over 10 s, translation",
                                                    "Median change in RTE over 10 s, translation"))
                assert "lower is better" in seen["subtitle"][0] and "dewarp: none" in seen["subtitle"][0]
                assert seen["xtitle"] == ["dewarp"] and seen["ytitle"][0].startswith(("change", "median change"))
                assert seen["xzero"] == 0 and seen["yzero"] == 1  # the baseline's line, none through a column
                legend, plot, whole = seen["legend"], seen["plot"], seen["chart"]
                assert legend[1] >= plot[3] - 1  # below the plot, not beside it
                assert whole[0] - 1 <= legend[0] and legend[2] <= whole[2] + 1
                if name == "ablation":
                    # the diverged run sits far past +100 %: ticks label that part of the axis too
                    assert max(labelled) > 100 and sum(t > 100 for t in labelled) >= 2
            if os.environ.get("LOBENCH_SCREENSHOTS"):
                page.screenshot(path=f"{os.environ['LOBENCH_SCREENSHOTS']}/experiment-{name}-{width}.png",
                                full_page=True)
            # nothing runs off the side of the window: wide tables scroll inside their own box
            assert page.evaluate("() => document.documentElement.scrollWidth") <= width
    finally:
        context.close()


@pytest.mark.parametrize("width", list(WIDTHS.values()), ids=list(WIDTHS))
def test_every_page_fits_the_window_at_desktop_and_phone_width(stored, signed_in, server, width):
    """The runs table overflowed a 1400 px window, and at 390 px titles, legends and tables ran off the side:
    no page is wider than the window, and no chart's title or legend is wider than its chart."""
    run = next(r for r in experiment_runs(stored["sessions"], stored["ids"]["ablation"])
               if r.sequence == SEQS[0] and r.params["dewarp"]["method"] == "imu")
    context = signed_in.browser.new_context(viewport={"width": width, "height": 900})
    context.add_cookies([{"name": TOKEN_COOKIE, "value": stored["token"], "url": server}])
    page = context.new_page()
    try:
        for path in ("/", "/leaderboard", f"/experiments/{stored['ids']['kiss']}", f"/runs/{run.id}"):
            response = page.goto(server + path)
            assert response is not None and response.status == 200
            if path.startswith("/runs/"):
                page.wait_for_selector("#chart-scans.js-plotly-plot")
            if os.environ.get("LOBENCH_SCREENSHOTS"):
                name = path.strip("/").replace("/", "-") or "experiments"
                page.screenshot(path=f"{os.environ['LOBENCH_SCREENSHOTS']}/{name}-{width}.png", full_page=True)
            assert page.evaluate("() => document.documentElement.scrollWidth") <= width, path
            overflowing = page.evaluate("""() => [...document.querySelectorAll('.js-plotly-plot')].flatMap(chart => {
                const box = chart.getBoundingClientRect();
                return [...chart.querySelectorAll('.gtitle, .legend')].filter(part => {
                    const r = part.getBoundingClientRect();
                    return r.left < box.left - 1 || r.right > box.right + 1;
                }).map(part => chart.id + ' ' + part.getAttribute('class'));
            })""")
            assert overflowing == [], path
    finally:
        context.close()
