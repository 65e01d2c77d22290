"""Tables from summaries, and the report: files inside DIR, renders in headless Chromium."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from recovlm.cli import app
from recovlm.eval.bench import BenchOptions, run_bench
from recovlm.eval.config import load_plan
from recovlm.eval.report import write_report
from recovlm.eval.tables import load_cells, table_costs, table_three, write_tables

runner = CliRunner()


REF_CELL = "lego-pick__reference__-__-"
VLM_CELL = "lego-pick__vlm__original__openai-test-model"
GOOD_PLAN = ["Move to pickup location", "Pick"]  # right for fail_to_pick, wrong for the others


def _vlm_answer(req) -> str:
    """The fake model: free text, and for the structured summary a fail_to_pick answer."""
    import json as _json
    if not req.json.get("response_format"):
        return "No block is attached to the gripper."
    if req.json["response_format"]["json_schema"]["name"] == "JudgeVerdict":
        return _json.dumps({"correct": True, "explanation": "it says the gripper is empty"})
    return _json.dumps({"detected": True, "failure_type": "fail_to_pick",
                        "reason": "the gripper is empty", "plan": GOOD_PLAN})


@pytest.fixture(scope="module")
def sweep(tmp_path_factory, trials_root) -> Path:
    root = tmp_path_factory.mktemp("sweep")
    cfg = root / "cfg.yaml"
    cfg.write_text("name: rep\ndescription: \"MuJoCo's scenes & <b>tags</b>\"\n"
                   "episodes: 2\ngroups:\n  - tasks: [target-reach]\n    policies: [reference]\n")
    run_bench(load_plan(cfg), root / "out", BenchOptions())
    _task_level_cells(root / "out")
    return root / "out"


def _task_level_cells(root: Path) -> None:
    """Two lego-pick cells written by the real suite runner: the reference recoverer on every
    trial of the single structure set, and the VLM recoverer (original prompt, against the fake
    OpenAI server) on three trials, one of which needs verified replanning."""
    from tests.conftest_servers import make_openai_server
    from recovlm.tasklevel.cli import make_judge, make_recoverer
    from recovlm.tasklevel.kind import run_suite

    run_suite("lego-pick", make_recoverer("reference"), seeds=1, out=root / REF_CELL,
              structure_sets=["single"])
    server = make_openai_server()
    server.default = _vlm_answer
    try:
        from recovlm.vlm.options import ModelOptions

        model = ModelOptions(spec="openai:test-model", base_url=server.url + "/v1")
        rec = make_recoverer("vlm", "original", model)
        judge = make_judge("vlm", model=model)
        run_suite("lego-pick", rec, seeds=1, out=root / VLM_CELL, structure_sets=["single"],
                  failures=["fail_to_pick", "pick_multiple", "none"], judge=judge)
    finally:
        server.close()


def test_tables_have_ours_paper_and_counts(sweep):
    write_tables(sweep)
    t1 = (sweep / "table_I.md").read_text()
    assert "0.016" in t1 and "65.78%" in t1 and "reference" in t1 and "ceiling" in t1
    t2 = (sweep / "table_II.md").read_text()
    assert "215" in t2 and "31.42%" in t2
    cells = load_cells(sweep)
    t3 = table_three(cells)
    vlm_eps = next(c for c in cells if c.key == VLM_CELL).trials
    col = {h: i for i, h in enumerate(t3.header)}
    fail_row = next(r for r in t3.rows if r[0].startswith("(1)") and "vlm" in r[2])
    assert fail_row[col["samples"]] == "1" and fail_row[col["D"]].startswith("1/1")
    assert fail_row[col["A (judge)"]].startswith("1/1")
    assert fail_row[col["A closed set"]].startswith("1/1")
    assert fail_row[col["P (rebuilds)"]].startswith("1/1")
    assert fail_row[col["paper D / A / P"]] == "- (paper: totals only)"  # an original cell
    assert "judge openai:test-model" in fail_row[col["mode"]]
    assert "sampling release" in fail_row[col["mode"]]
    # pick multiple: the judge said yes, but it named fail_to_pick from the list
    pm = next(r for r in t3.rows if r[0].startswith("(2)") and "vlm" in r[2])
    assert pm[col["A (judge)"]].startswith("1/1") and pm[col["A closed set"]].startswith("0/1")
    ref = next(r for r in t3.rows if r[0].startswith("(1)") and "reference" in r[2])
    assert ref[col["paper D / A / P"]] == "15 / 15 / 8" and "judge rule" in ref[col["mode"]]
    summary = next(r for r in t3.rows if r[0].startswith("**Summary") and "vlm" in r[2])
    assert "109 / 103 / 79 (original prompt, of 120)" in summary[col["paper D / A / P"]]
    ref_sum = next(r for r in t3.rows if r[0].startswith("**Summary") and "reference" in r[2])
    assert "116 / 110 / 88 (optimized, of 120)" in ref_sum[col["paper D / A / P"]]
    # costs: the task-level cell's turns and judge calls are its queries (the reference: none)
    costs = table_costs(cells)
    by_cell = {r[0]: r for r in costs.rows}
    judged = [ep.grading.judge.turn for ep in vlm_eps
              if ep.grading.judge and ep.grading.judge.turn]
    assert len(judged) == 2  # the two failure trials, both detected; none for the success one
    turns = [t for ep in vlm_eps for t in ep.turns] + judged
    assert len(turns) >= 8  # detection + summary + branch per trial, replans, judge calls
    row = by_cell[VLM_CELL]
    assert row[1] == "3" and row[3] == str(len(turns))
    assert row[4] == str(sum(t.input_tokens for t in turns)) != "0"
    assert row[5] == str(sum(t.output_tokens for t in turns)) != "0"
    assert by_cell[REF_CELL][3] == "0"
    total = costs.rows[-1]
    assert total[3] == str(len(turns)) and total[4] == row[4]
    csv_text = (sweep / "table_I.csv").read_text()
    assert csv_text.startswith("table,row,source,column,mean,ci_lo,ci_hi")


@pytest.fixture(scope="module")
def reported(sweep) -> Path:
    """The sweep with its report, built once through the CLI (``recovlm report DIR``) for the
    tests that read it."""
    result = runner.invoke(app, ["report", str(sweep)])
    assert result.exit_code == 0, result.output
    return sweep


def _pages(sweep: Path) -> dict[Path, str]:
    """The report's HTML pages: the overview and every cell's page."""
    return {p: p.read_text() for p in [sweep / "report.html",
                                       *sorted((sweep / "report_cells").glob("*.html"))]}


def _cell_page(sweep: Path, cell: str) -> str:
    return (sweep / "report_cells" / f"{cell}.html").read_text()


def test_report_files_stay_inside_the_folder(reported):
    sweep = reported
    html = (sweep / "report.html").read_text()
    md = (sweep / "report.md").read_text()
    assert "Table I" in html and "Table III" in md and "Failures first" in html
    pages = _pages(sweep)
    assert len(pages) == 1 + len(load_cells(sweep))  # a page per cell
    srcs = re.findall(r'src="([^"]+)"', html)
    assert any(s.endswith(".gif") for s in srcs) and any(s.endswith(".png") for s in srcs)
    cell_srcs = [s for p, text in pages.items() if p.parent.name == "report_cells"
                 for s in re.findall(r'src="([^"]+)"', text)]
    assert any("frames/ep000/step00" in s for s in cell_srcs)
    for page, text in pages.items():
        for s in re.findall(r'(?:src|href)="([^"#]+)', text):
            if s.startswith("file://"):  # a trial's full image in the trial cache, on demand
                continue
            assert not s.startswith(("/", "http")), s
            assert (page.parent / s).is_file(), f"{page.name}: missing {s}"
    assert (sweep / "report_assets" / f"confusion_{VLM_CELL}.png").exists()
    assert (sweep / "report_assets" / f"confusion_{REF_CELL}.png").exists()
    assert "This report is a folder" in html and "This report is a folder" in md
    # the task-level cells name their mode; the new columns are shown per trial
    # (the VLM cell's own model judged it: marked self-judged, issue 25)
    # ... with the offline rule judge's agreement beside it
    assert re.search(r"judge openai:test-model \(self-judged: the model grades its own "
                     r"analysis\), rule judge agrees \d+/\d+, sampling release, 1 repeat", html)
    assert "judge rule, 1 repeat" in html and "Mode: judge rule" in md
    assert "A closed set" in html and "P minimal" in html
    page = _cell_page(sweep, VLM_CELL)
    assert "free-text analysis" in page
    assert "No block is attached to the gripper." in page  # the judged text


def test_markdown_is_not_html_escaped_and_html_is(reported):
    """report.md is Markdown: quotes, ampersands and angle brackets stay as written (each
    table's Markdown verbatim); report.html escapes them."""
    sweep = reported
    md = (sweep / "report.md").read_text()
    page = (sweep / "report.html").read_text()
    assert "MuJoCo's scenes & <b>tags</b>" in md  # the config's description
    escape = re.search(r".{0,30}&(#\d+|#x[0-9a-f]+|amp|lt|gt|quot|apos);.{0,30}", md)
    assert escape is None, escape.group(0)
    for t in write_tables(sweep):
        assert t.markdown() in md, t.name
    assert "MuJoCo&#39;s scenes &amp; &lt;b&gt;tags&lt;/b&gt;" in page
    assert "<b>tags</b>" not in page


def test_single_file_report_opens_alone(sweep, tmp_path):
    """--single-file: one HTML file that holds its images, so a copy of it alone, away from
    its folder, still refers to no local file."""
    import base64
    import io

    from PIL import Image

    result = runner.invoke(app, ["report", str(sweep), "--single-file"])
    assert result.exit_code == 0, result.output
    folder_page = (sweep / "report.html").read_text()
    alone = tmp_path / "elsewhere" / "report.html"
    alone.parent.mkdir()
    shutil.copy(sweep / "report_single.html", alone)
    page = alone.read_text()
    refs = re.findall(r'(?:src|href)\s*=\s*["\']([^"\']*)["\']', page)
    assert refs
    local = [r for r in refs if not r.startswith(("data:", "#", "http://", "https://"))]
    assert not local, local[:5]
    assert "url(" not in page  # no stylesheet reference either
    srcs = re.findall(r'src="([^"]+)"', page)
    # every picture of the overview kept, and the cells' browsers inline with theirs
    assert len(srcs) > len(re.findall(r'src="([^"]+)"', folder_page))
    assert "Episode and trial browser" in page and "No block is attached to the gripper." in page
    kinds = {s.split(";")[0] for s in srcs}
    assert kinds == {"data:image/png", "data:image/jpeg", "data:image/gif"}, kinds
    for s in srcs:
        with Image.open(io.BytesIO(base64.b64decode(s.split(",", 1)[1]))) as im:
            im.load()  # a real image
            if not s.startswith("data:image/png"):  # frames and GIFs downscaled
                assert im.width <= 320 * 2, im.size  # (a GIF: cameras side by side)
    assert "one self-contained file" in page and "This report is a folder" not in page


def test_report_shows_task_level_trials(reported):
    """Suite records (trial, turns, summary; no episode or n_steps) get their own browser
    entries: images, each turn's question and answer, summary, grade, replanning, types."""
    import html as _html
    sweep = reported
    page = _cell_page(sweep, VLM_CELL) + _cell_page(sweep, REF_CELL)
    assert "episode None" not in page and "None steps" not in page and "step None" not in page
    vlm = [json.loads(line) for line in (sweep / VLM_CELL / "episodes.jsonl").read_text().splitlines()]
    for rec in vlm:
        assert _html.escape(rec["trial"]) in page
    for cell in (REF_CELL, VLM_CELL):
        srcs = re.findall(r'src="([^"]+)"', _cell_page(sweep, cell))
        trial_imgs = [s_.removeprefix("../") for s_ in srcs if f"trials/{cell}/" in s_]
        n = len((sweep / cell / "episodes.jsonl").read_text().splitlines())
        assert len(trial_imgs) == 2 * n, cell  # reference and observation per trial
        assert any(s_.endswith("_reference.jpg") for s_ in trial_imgs)
        assert any(s_.endswith("_observation.jpg") for s_ in trial_imgs)
        for s_ in trial_imgs:
            assert (sweep / s_).is_file()
    first = vlm[0]["turns"][0]
    assert _html.escape(first["text"][:60]) in page  # the question as sent
    assert "No block is attached to the gripper." in page  # the answer
    assert "the gripper is empty" in page  # the structured summary's reason
    assert "structured summary" in page and "P after verified replanning" in page
    multiple = next(r for r in vlm if r["failure_type"] == "pick_multiple")
    assert multiple["replans"] and "verified replanning" in page
    assert _html.escape(multiple["replans"][0]["reason"]) in page
    assert _html.escape(multiple["grading"]["plan_reason"]) in page  # the verifier's reason
    assert "named <span class=\"bad\">fail_to_pick</span>" in page  # true vs named type
    assert "{" + "failure_list}" not in page  # the summary turn is logged as sent
    md = (sweep / "report.md").read_text()
    assert f"### {VLM_CELL}: trials" in md and "| pick_multiple | fail_to_pick |" in md


def test_report_of_a_single_run_folder(tmp_path):
    out = tmp_path / "run"
    assert runner.invoke(app, ["run", "target-reach", "--episodes", "1", "--out", str(out)]).exit_code == 0
    write_report(out)
    assert "../frames/ep000/step00_top.jpg" in (out / "report_cells" / "run.html").read_text()


def test_report_of_an_empty_folder_is_a_clear_error(tmp_path):
    result = runner.invoke(app, ["report", str(tmp_path)])
    assert result.exit_code == 2 and "no" in result.output and "summary.json" in result.output


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


@pytest.mark.skipif(CHROMIUM is None, reason="chromium not installed (apt-get install -y chromium)")
def test_report_renders_in_headless_chromium(reported, tmp_path):
    sweep = reported
    flags = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
             "--disable-component-update", "--disable-sync", "--no-first-run",
             f"--user-data-dir={tmp_path / 'profile'}"]
    url = (sweep / "report.html").resolve().as_uri()
    dom = subprocess.run(flags + ["--dump-dom", url], capture_output=True, text=True, timeout=90)
    assert dom.returncode == 0, dom.stderr[-500:]
    assert "Table I: motion-level tasks" in dom.stdout and "<img" in dom.stdout
    shot = tmp_path / "shot.png"
    subprocess.run(flags + ["--window-size=1200,1600", f"--screenshot={shot}", url],
                   capture_output=True, timeout=90, cwd=tmp_path)
    from PIL import Image
    import numpy as np
    im = np.asarray(Image.open(shot).convert("L"))
    assert im.std() > 10  # not a blank page


def test_the_gallery_shows_the_worst_episodes_first_with_captioned_gifs(tmp_path):
    """Default: the gallery holds each cell's two worst episodes (by the task's headline
    metric), each a GIF of the saved frames, 200 px a camera, 0.4 s a frame, captioned;
    ``gif_episodes`` sets how many (-1: a GIF of every episode). The cell's page lists its
    episodes worst first."""
    from PIL import Image

    from recovlm.api import load_run
    from recovlm.eval.report_browser import CAPTION_PX, GIF_WIDTH

    out = tmp_path / "run"
    assert runner.invoke(app, ["run", "target-reach", "--episodes", "3", "--out", str(out)]
                         ).exit_code == 0
    coverage = {r.episode: r.metrics["coverage"] for r in load_run(out).records}
    worst = sorted(coverage, key=coverage.get)
    write_report(out)
    gifs = sorted((out / "report_assets").glob("*.gif"))
    assert [g.name for g in gifs] == sorted(f"run_ep{i:03d}.gif" for i in worst[:2])
    n_cams = len(list((out / "frames" / "ep000").glob("step00_*.jpg")))
    with Image.open(gifs[0]) as im:
        assert im.width == GIF_WIDTH * n_cams and im.info.get("duration") == 400
        assert getattr(im, "n_frames", 1) > 1
        im.seek(1)  # a step's frame: its caption strip under the cameras
        strip = np.asarray(im.convert("RGB"))[-CAPTION_PX:]
        assert (strip > 200).mean() > 0.6 and (strip < 60).any()  # white, with dark text
    html = (out / "report.html").read_text()
    assert html.count('<div class="card') == 2 and "Failures first" in html
    page = (out / "report_cells" / "run.html").read_text()
    order = [int(i) for i in re.findall(r'id="ep(\d+)"', page)]
    assert order == worst  # worst first
    # the cell's score with its CI beside the paper's, drawn for target-reach's column
    assert (out / "report_assets" / "scores_target-reach.png").stat().st_size > 1000
    assert "Scores with their confidence intervals" in html
    write_report(out, gif_episodes=-1)
    assert len(list((out / "report_assets").glob("*.gif"))) == 3
    write_report(out, gif_episodes=1)  # an earlier report's GIFs go
    assert [g.name for g in (out / "report_assets").glob("*.gif")] == [f"run_ep{worst[0]:03d}.gif"]


def test_the_single_file_embeds_nothing_from_outside_the_run_folder(tmp_path):
    """A record whose frame path points out of the run folder ('../..', an absolute path, a
    symlink to elsewhere) is not read into report_single.html (issue 26)."""
    from PIL import Image

    from recovlm.eval.report import _embedded_image, _inside

    run = tmp_path / "run"
    (run / "frames").mkdir(parents=True)
    Image.new("RGB", (8, 8)).save(run / "frames" / "a.jpg")
    secret = tmp_path / "secret.jpg"
    Image.new("RGB", (8, 8), (255, 0, 0)).save(secret)
    (run / "frames" / "link.jpg").symlink_to(secret)
    assert _inside(run, "frames/a.jpg") == (run / "frames" / "a.jpg").resolve()
    for hostile in ("../secret.jpg", str(secret), "frames/link.jpg", "frames/../../secret.jpg"):
        assert _inside(run, hostile) is None, hostile
    assert _embedded_image(_inside(run, "frames/a.jpg"), 4).startswith("data:image/jpeg")


@pytest.mark.parametrize("content,match", [('{"metrics": 5', "cannot be read"),
                                           ("[1, 2]", "holds a list, not a summary"),
                                           ('{"task": "t", "metrics": {"m": 5}}', "metrics.m")])
def test_a_damaged_summary_is_one_line(tmp_path, content, match):
    cell = tmp_path / "sweep" / "cell"
    cell.mkdir(parents=True)
    (cell / "summary.json").write_text(content)
    result = runner.invoke(app, ["report", str(tmp_path / "sweep")])
    assert result.exit_code != 0 and "Traceback" not in result.output
    lines = [ln for ln in result.output.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1 and match in lines[0], result.output


def test_a_cell_shows_each_prompt_message_once():
    """The browser shows a message in full the first time its cell sends it, and after that
    where it was shown: the paper protocol's report was 23 MB of repeated system prompts."""
    from recovlm.eval.records import ModelCall
    from recovlm.eval.report_browser import shown_once as _shown_once

    def query(question: str) -> ModelCall:
        return ModelCall(messages=[{"role": "system", "parts": ["You control a robot arm."]},
                                   {"role": "user", "parts": [{"image": "side"}, question]}])

    shown: dict = {}
    first = _shown_once(query("Where is the marker?"), shown, "episode 0, step 1")
    assert first == {"prompt": "[system] You control a robot arm.\n[user] <image side>\n"
                               "Where is the marker?", "prompt_ref": ""}
    again = _shown_once(query("Where is the marker?"), shown, "episode 1, step 1")
    assert again == {"prompt": "", "prompt_ref": "2 messages as in episode 0, step 1"}
    other = _shown_once(query("And now?"), shown, "episode 1, step 2")
    assert other == {"prompt": "[user] <image side>\nAnd now?",
                     "prompt_ref": "1 message as in episode 0, step 1"}
    # a continuing query's copy of the answer shown just before is not shown again
    answered = ModelCall(messages=[{"role": "user", "parts": ["Which way?"]}], answer="left")
    _shown_once(answered, shown, "episode 2, step 1")
    follow = ModelCall(messages=[{"role": "user", "parts": ["Which way?"]},
                                 {"role": "assistant", "parts": ["left"]},
                                 {"role": "user", "parts": ["As JSON."]}])
    assert _shown_once(follow, shown, "episode 2, step 1") == {
        "prompt": "[user] As JSON.", "prompt_ref": "2 messages as in episode 2, step 1"}
