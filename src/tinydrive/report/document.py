"""The run report: ``report.md`` and a self-contained ``report.html`` (figures embedded as PNG data).

Both are rendered from one list of blocks (headings, paragraphs, tables,
figures), so they say the same thing. ``write_demo_report(out, state)`` writes
the main job's report from its run directory: the networks, the closed loop
(Fig. 3A/3B), float vs int8, the firmware, the targets (Fig. 4), the paper's
deployment figures beside ours, and what produced them.
"""

from __future__ import annotations

import base64
import html
import json
import re
from pathlib import Path
from typing import Any, Callable

from tinydrive.storage import write_atomic

Block = tuple  # ("h1"|"h2"|"p", text) | ("table", header, rows) | ("img", path, caption) | ("code", text)

_CSS = """body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;max-width:1100px;margin:2em auto;
padding:0 1em;color:#1b1b1b;line-height:1.45}table{border-collapse:collapse;margin:1em 0;font-size:0.9em}
th,td{border:1px solid #ccc;padding:4px 8px;text-align:left}th{background:#f3f3f3}td.n{text-align:right}img{max-width:100%;border:1px solid #ddd}figure{margin:1.5em 0}
figcaption{font-size:0.9em;color:#555}code,pre{background:#f6f6f6;padding:2px 4px}pre{padding:0.8em;
overflow-x:auto}h2{border-bottom:1px solid #ddd;padding-bottom:0.2em;margin-top:2em}"""


def render_markdown(blocks: list[Block], base: Path) -> str:
    """The blocks as Markdown; figure paths relative to ``base``."""
    out: list[str] = []
    for block in blocks:
        kind = block[0]
        if kind == "h1":
            out += [f"# {block[1]}", ""]
        elif kind == "h2":
            out += [f"## {block[1]}", ""]
        elif kind == "p":
            out += [block[1], ""]
        elif kind == "code":
            out += ["```", block[1], "```", ""]
        elif kind == "table":
            header, rows = block[1], block[2]
            out.append("| " + " | ".join(header) + " |")
            out.append("|" + "---|" * len(header))
            out += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
            out.append("")
        elif kind == "img":
            path = Path(block[1])
            out += [f"![{block[2]}]({path.relative_to(base) if path.is_relative_to(base) else path})", ""]
    return "\n".join(out)


#: A table cell right-aligned as a number: digits with separators, signs, units and the +- of a spread.
_NUMBER = re.compile(r"^[-+–]?[\d,.]+( ?(%|±|\+-) ?[\d,.]*)*( ?(%|ms|uJ|s|B|x))?$")


def _cell(value: Any) -> str:
    text = str(value)
    return f'<td class="n">{_inline(text)}</td>' if _NUMBER.match(text) else f"<td>{_inline(text)}</td>"


def _inline(text: str) -> str:
    """Markdown's backticks as <code>, everything else escaped."""
    parts = html.escape(text).split("`")
    return "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))


def render_html(blocks: list[Block], title: str) -> str:
    """The blocks as one self-contained HTML page (every figure a ``data:image/png`` URI)."""
    body: list[str] = []
    for block in blocks:
        kind = block[0]
        if kind in ("h1", "h2"):
            body.append(f"<{kind}>{_inline(block[1])}</{kind}>")
        elif kind == "p":
            body.append(f"<p>{_inline(block[1])}</p>")
        elif kind == "code":
            body.append(f"<pre><code>{html.escape(block[1])}</code></pre>")
        elif kind == "table":
            head = "".join(f"<th>{_inline(str(h))}</th>" for h in block[1])
            rows = "".join("<tr>" + "".join(_cell(c) for c in row) + "</tr>" for row in block[2])
            body.append(f"<table><thead><tr>{head}</tr></thead><tbody>{rows}</tbody></table>")
        elif kind == "img":
            data = base64.b64encode(Path(block[1]).read_bytes()).decode("ascii")
            body.append(f'<figure><img alt="{html.escape(block[2])}" src="data:image/png;base64,{data}">'
                        f"<figcaption>{_inline(block[2])}</figcaption></figure>")
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
            f"<style>{_CSS}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")


def write_report(out: str | Path, blocks: list[Block], title: str) -> tuple[Path, Path]:
    """Write ``out/report.md`` and ``out/report.html``; return their paths."""
    out = Path(out)
    md = write_atomic(out / "report.md", render_markdown(blocks, out))
    page = write_atomic(out / "report.html", render_html(blocks, title))
    return md, page


def _stages_table(state: dict[str, Any]) -> Block:
    """The job's stages with their seconds."""
    return ("table", ["stage", "seconds"], [[name, f"{info['seconds']:.0f}"] for name, info in state["stages"].items()
                                            if "seconds" in info])


def _pct(x: float | None, digits: int = 1) -> str:
    return "–" if x is None else f"{100 * x:.{digits}f} %"


def _read(path: Path) -> Any:
    return json.loads(path.read_text())


def _demo_link(out: Path) -> list[Block]:
    from tinydrive.data.published import published_set, published_sets_available

    if not published_sets_available(("Dset-2.0", "Dset-1.0")):
        return [("p", "The link figures (simulated against published sets) need the published recordings "
                      "(`$TINYDRIVE_DATA`); they were not found, so there is no link here.")]
    sets = out / "loop" / "sets"
    return link_blocks(out, [("Dset-2.0", sets / "sim-2.0", published_set("Dset-2.0")),
                             ("Dset-1.0", sets / "initial", published_set("Dset-1.0"))],
                       "The loop's simulated 2.0 ms set and its initial 1.0 ms set against the published Dset-2.0 "
                       "and Dset-1.0 (found in `$TINYDRIVE_DATA`).")


def _rules_blocks(out: Path, manifest: dict[str, Any]) -> list[Block]:
    """The keep-rule table: the deployed network at each collection point under each rule (the demo's rules stage)."""
    from tinydrive.loop.imitation import read_manifest

    deployed = manifest["config"]["deployed"]
    runs = {manifest["config"]["rule"]: manifest}
    for folder in sorted((out / "rules").glob("*/")) if (out / "rules").is_dir() else []:
        other = read_manifest(folder)
        runs[other["config"]["rule"]] = other
    names = [p["name"] for p in manifest["points"] if p.get("kind") == "collect"]
    rows, notes = [], []
    for rule, run in runs.items():
        by_name = {p.get("name"): p for p in run["points"]}
        cells, rates, labels = [], [], []
        for name in names:
            p = by_name.get(name, {})
            if p.get("status") == "complete":
                cells.append(_pct(p["accuracy"]["deployment"][deployed]["int8"]["mean"]))
                rates.append(_pct(p.get("discovery_rate")))
                labels.append(_pct(p.get("label_accuracy")))
            elif p.get("status") == "stopped":
                cells.append("stopped")
                rates.append(_pct(p["kept"] / p["visited"] if p.get("visited") else None))
                labels.append("–")
                notes.append(f"{rule}: {p.get('stopped', 'stopped')}")
            else:
                cells.append("–")
                rates.append("–")
                labels.append("–")
        rows.append([rule, *cells, " / ".join(rates), " / ".join(labels)])
    blocks: list[Block] = [
        ("h2", "Keep rules"),
        ("p", f"{deployed.upper()} int8 on the deployment test after each collection, one loop per rule (the "
              "same label budget); rate: frames kept of frames visited; labels: the expert's labels of the kept "
              "frames that are the map's truth."),
        ("table", ["rule", *names, "rate", "labels"], rows)]
    if notes:
        blocks.append(("p", "A collection stops when its rate so far cannot reach its target within the bound of "
                            "frames visited per sample wanted; no point after it is trained. " + " ".join(notes)))
    return blocks


def link_blocks(out: Path, pairs: list[tuple[str, Path, Path]], note: str) -> list[Block]:
    """The sim-to-real link: simulated ``(name, simulated set, published set)`` training splits compared per state
    (:mod:`tinydrive.report.realism`), a table and ``out/link.png``."""
    import numpy as np

    from tinydrive.data import load_dataset
    from tinydrive.report.realism import compare, realism_figure
    from tinydrive.states import STATES

    published = {name: load_dataset(pub) for name, _sim, pub in pairs}
    splits = [(name, load_dataset(sim).split("training"), published[name].split("training"))
              for name, sim, _pub in pairs]
    tables = {f"sim vs {name}": compare(s.lines, s.states, p.lines, p.states) for name, s, p in splits}
    if {"Dset-2.0", "Dset-1.0"} <= set(published):  # the scale: two published sessions, and one set's own splits
        a, b = published["Dset-2.0"].split("training"), published["Dset-1.0"].split("training")
        t = published["Dset-1.0"].split("test")
        tables["Dset-2.0 vs Dset-1.0 (scale)"] = compare(a.lines, a.states, b.lines, b.states)
        tables["Dset-1.0 train vs test (floor)"] = compare(t.lines, t.states, b.lines, b.states)
    realism_figure(splits, out / "link.png")
    rows = [[state, *[f"{tab[state][0]:.1f} / {tab[state][1]:.1f}" if state in tab else "–"
                      for tab in tables.values()]] for state in STATES]
    rows.append(["mean W1", *[f"{np.mean([v[0] for v in tab.values()]):.1f}" for tab in tables.values()]])
    return [("h2", "The link: simulated against published sets"),
            ("p", note + " Per state: the Wasserstein distance of the pixel values / the mean |difference| of the "
                         "mean profiles, in DN, training splits; for scale, the same between two published "
                         "sessions and between one published set's own training and test splits."),
            ("table", ["state", *tables], rows),
            ("img", out / "link.png", "Mean profiles and pixel histograms per state: simulated (red) over "
                                      "published (black)")]


#: What the page written after every stage rendered already in this process: the same inputs (files with the
#: same size and time) give the same blocks and figures, so a page written again redraws only what changed.
_DONE: dict[tuple, Any] = {}


def _set_files(out: Path) -> list[Path]:
    """The generated sets' summaries: what the audit and the link figures are computed from."""
    sets = out / "loop" / "sets"
    return sorted(sets.glob("*/generate.json")) if sets.is_dir() else []


def _once(key: tuple, make: Callable[[], Any], *outputs: Path) -> Any:
    """``make()``, or what it gave before in this process for the same ``key`` (paths in it compared by size and
    modification time) while the files it wrote (``outputs``) are still there."""
    stamp = tuple((str(k), k.stat().st_mtime_ns, k.stat().st_size) if isinstance(k, Path) and k.exists() else k
                  for k in key)
    if stamp in _DONE:
        done = _DONE[stamp]
        figures = [b[1] for b in done if isinstance(b, tuple) and b[0] == "img"] if isinstance(done, list) else []
        if all(Path(path).is_file() for path in [*outputs, *figures]):
            return done
    _DONE[stamp] = result = make()
    return result


def _sim_audit(out: Path) -> dict[str, Any]:
    from tinydrive.data.audit import audit

    folders = sorted(p for p in (out / "loop" / "sets").iterdir() if p.is_dir() and not p.name.startswith("."))
    return audit(folders).to_json()


#: The demo's stages, in order, with the report section each one fills (for the page written between stages).
DEMO_SECTIONS = {"loop": "the simulated sets, the closed loop (Fig. 3A, 3B), float and int8",
                 "rules": "the keep rules", "deploy": "the students as Cortex-M4 firmware",
                 "targets": "latency and energy (Fig. 4), the paper's deployment figures", "report": "this page"}


def _done(state: dict[str, Any], stage: str) -> bool:
    return state["stages"].get(stage, {}).get("status") == "complete"


def _to_come(state: dict[str, Any]) -> list[Block]:
    """A line naming the stages still to come (nothing once every stage before the report is done)."""
    pending = [f"`{name}` ({what})" for name, what in DEMO_SECTIONS.items() if name != "report" and not _done(state, name)]
    if not pending:
        return []
    return [("p", "**This run is not finished**: the page is written again after every stage. Still to come: "
                  + "; ".join(pending) + ".")]


def _prerequisite_blocks(state: dict[str, Any]) -> list[Block]:
    """The optional parts the run went without (what was skipped, and how to get them)."""
    items = [r for r in state.get("prerequisites", {}).get("items", []) if not r["required"] and r["found"] is None]
    return [("p", f"**Skipped: {r['name']}** is not on this machine, so {r['effect']}. To include it: {r['fix']}.")
            for r in items]


def _loop_blocks(out: Path, manifest: dict[str, Any]) -> list[Block]:
    """The loop stage's sections: the simulated sets, the loop's table and figures, float against int8."""
    from tinydrive.report.loop import students_at_chance, write_loop_report

    _once(("loop report", out / "loop" / "loop.json"), lambda: write_loop_report(out / "loop", manifest),
          out / "loop" / "fig3a.png", out / "loop" / "fig3b.png")
    points = [p for p in manifest["points"] if p.get("status") == "complete"]
    models = manifest["config"]["models"]
    seeds = ", ".join(map(str, manifest["config"]["seeds"]))
    return [
        ("h2", "The simulated sets (audit)"),
        ("p", "What the loop generated (`loop/sets`): rows per split, repeated rows, rows of one split also in "
              "another, bad files."),
        _audit_table(_once(("audit", *_set_files(out)), lambda: _sim_audit(out))),
        ("h2", "The closed loop (Fig. 3A, 3B)"),
        ("p", f"Networks {', '.join(models)}, seeds {seeds}; the int8 students at "
              "every point on the deployment test (the unseen track under the deployment light) and on the "
              "simulated Dset-1.0 test. Expert (CVA, its own auto-exposed camera) on the same frames: "
              + ", ".join(f"{k} {_pct(v)}" for k, v in manifest.get("expert", {}).items()) + "."),
        ("table", ["point", "visited", "kept", "seconds", *[f"{m} deployment" for m in models],
                   *[f"{m} sim-1.0" for m in models]],
         [[p["name"], p.get("visited", 0), p.get("kept", 0), f"{sum(p['seconds'].values()):.0f}",
           *[_pct(p["accuracy"]["deployment"][m]["int8"]["mean"]) for m in models],
           *[_pct(p["accuracy"]["sim-1.0"][m]["int8"]["mean"]) for m in models]] for p in points]),
        *[("p", f"**{note}**") for note in students_at_chance(out / "loop", manifest)],
        ("img", out / "loop" / "fig3a.png", "Fig. 3A: every network's int8 accuracy at every point"),
        ("img", out / "loop" / "fig3b.png", "Fig. 3B: the deployed network on the 1.0 and 2.0 ms tests"),
    ]


def _float_int8_blocks(manifest: dict[str, Any]) -> list[Block]:
    points = [p for p in manifest["points"] if p.get("status") == "complete"]
    models = manifest["config"]["models"]
    return [
        ("h2", "Float and int8 (tflite scheme), last point"),
        ("table", ["network", "deployment float", "deployment int8", "sim-1.0 float", "sim-1.0 int8"],
         [[m, *[_pct(points[-1]["accuracy"][t][m][k]["mean"]) for t in ("deployment", "sim-1.0")
                for k in ("float", "int8")]] for m in models]),
    ]


def _deploy_blocks(out: Path) -> list[Block]:
    deploy = _read(out / "deploy" / "deploy.json")
    return [
        ("h2", "The students as Cortex-M4 firmware"),
        ("p", "The last point's int8 students (first seed): a C99 module each, and firmware with our DSP kernels "
              "booted in QEMU (mps2-an386) on the deployment test set, every logit compared with the host engine's."),
        ("table", ["network", "lines", "accuracy in QEMU", "logits equal to the host", "ROM bytes", "RAM bytes",
                   "C module"],
         [[r["model"], r["n"], _pct(r["accuracy"]), "yes" if r["equal_to_host"] else "NO", f"{r['rom_bytes']:,}",
           f"{r['ram_bytes']:,}", f"`{r['c_source']}`"] for r in deploy]),
    ]


def demo_blocks(out: str | Path, state: dict[str, Any], models: tuple[str, ...] | None = None) -> list[Block]:
    """The report of a demo run (see the module docstring): the sections of the stages done so far, and a line
    naming those still to come. ``models``: the networks of the run (default: the loop's, once it is done)."""
    from tinydrive.loop.imitation import read_manifest
    from tinydrive.nets.costs import model_cost

    out = Path(out)
    manifest = read_manifest(out / "loop") if _done(state, "loop") else None
    if manifest is not None:
        models = tuple(manifest["config"]["models"])
    blocks: list[Block] = [
        ("h1", "tinydrive demo report"),
        ("p", "The whole flow on the built-in track world: simulated Dset-2.0/1.5/1.0-like sets, the closed "
              "imitation loop training the networks from scratch at every point, int8 quantization, C and "
              "Cortex-M4 firmware checked in QEMU, cycles in unicorn, latency and energy on the STM32L476, the "
              "NXP K64F and GAP8, and the paper's Fig. 4. Nothing here comes from the published recordings "
              "(`tinydrive reproduce` uses them)."),
        *_to_come(state),
        *_prerequisite_blocks(state),
        _stages_table(state),
        ("h2", "The networks (the paper's Table I)"),
        ("table", ["network", "parameters", "MACs (conv + FC)", "paper: kparams", "paper: kMACs"],
         [[m, f"{c.params:,}", f"{c.macs:,}", f"{c.paper_kparams}", f"{c.paper_kmacs}"]
          for m in models or () for c in [model_cost(m)]]),
        ("p", "The paper's Table I counts more operations (pooling, bias, activations); parameters match."),
    ]
    if manifest is not None:
        blocks += _loop_blocks(out, manifest)
        if _done(state, "rules"):
            blocks += _rules_blocks(out, manifest)
        blocks += [*_once(("link", *_set_files(out)), lambda: _demo_link(out)), *_float_int8_blocks(manifest)]
    if _done(state, "deploy"):
        blocks += _deploy_blocks(out)
    if _done(state, "targets"):
        blocks += _targets_blocks(out, "accuracy on the simulated Dset-1.0 test")
    if manifest is not None:
        blocks.append(("p", f"Loop configuration: `{json.dumps(manifest['config'])}`."))
    blocks += _environment_blocks(state)
    return blocks


def write_demo_report(out: str | Path, state: dict[str, Any],
                      models: tuple[str, ...] | None = None) -> tuple[Path, Path]:
    """Write the demo run's ``report.md`` and ``report.html`` (of the stages done so far); return their paths."""
    return write_report(out, demo_blocks(out, state, models), "tinydrive demo report")


#: The paper's figures beside which ``reproduce`` puts ours (Sec. IV, Fig. 3A text: Dset-1.0 after the loop).
PAPER_FIG3A_AFTER_LOOP = {"vnn3": 0.941, "vnn4": 0.974, "lenet5": 0.983}


def _targets_blocks(out: Path, accuracy_note: str) -> list[Block]:
    rows = [r for r in _read(out / "targets" / "estimate.json") if "stage" not in r]
    paper = _read(out / "targets" / "check-paper.json")
    return [
        ("h2", "Latency and energy per inference (the paper's Fig. 4)"),
        ("p", "Measured: the firmware run in unicorn with the Cortex-M4 timing table plus the board's flash wait "
              "states; modelled: X-CUBE-AI (CMSIS-NN x a factor calibrated on the paper) and GAP8 (PULP-NN rates); "
              "energy = power x latency, the powers calibrated on the paper (`tinydrive targets constants`). "
              "Throughput: frames per second of camera + processing, the student at 1.0 ms exposure against the "
              "CVA at 2.0 ms."),
        ("table", ["network", "scheme", "MCU", "backend", "how", "latency ms", "energy uJ", "MAC/cycle", "fps",
                   "fps / CVA"],
         [[r["model"], r["scheme"], r["mcu"], r["backend"], "measured" if r["measured"] else "modelled",
           f"{r['latency_ms']:.3f}", f"{r['energy_uj']:.1f}", f"{r['macs_per_cycle']:.3f}",
           f"{r['pipeline_fps']:.0f}", "–" if r.get("throughput_vs_cva") is None else f"{r['throughput_vs_cva']:.2f}"]
          for r in rows]),
        ("img", out / "targets" / "pareto.png", f"Fig. 4: {accuracy_note} vs latency, balloon area = energy, the "
                                                "Pareto front and the 1 ms target"),
        ("h2", "The paper's deployment figures beside ours"),
        ("p", "`tinydrive targets check-paper` (seeded weights: the backends' cycles depend on the layer shapes). "
              "Calibration figures fitted a constant and are not checks; the last column says why ours differs "
              "where it does."),
        ("table", ["figure", "paper", "ours", "ours / paper", "verdict", "how, and why it differs"],
         [[r["figure"], f"{r['paper']:.2f} {r['unit']}", *(["–", "–", "skipped", r["skipped"]] if r.get("skipped") else
           [f"{r['ours']:.3f} {r['unit']}", f"{r['ratio']:.2f}",
            "calibration" if r["calibration"] else ("ok" if r["within"] else "outside"), r["how"]])] for r in paper]),
    ]


def _audit_table(report: dict[str, Any]) -> Block:
    """The audit (``data audit --json``) as a table: rows per split, repeats, leakage, bad files."""
    rows = []
    for d in report["datasets"]:
        splits = d["splits"]
        dup = sum(x["rows"] for x in d["duplicates_within"])
        across = "; ".join(f"{x['b']} in {x['a']}: {x['rows']}" for x in d["duplicates_across"]) or "none"
        rows.append([d["name"] or Path(d["path"]).name, *[splits.get(s, {}).get("total", 0) for s in ("training", "test")],
                     dup, across, len(d["bad_files"])])
    return ("table", ["set", "training rows", "test rows", "repeated rows", "rows in another split", "bad files"], rows)


def _environment_blocks(state: dict[str, Any]) -> list[Block]:
    env = state.get("environment", {})
    return [
        ("h2", "What produced this"),
        ("code", env.get("command", "tinydrive")),
        ("p", f"Configuration: `{json.dumps(state['config'])}`."),
        ("p", "Packages: " + ", ".join(f"{k} {v}" for k, v in env.get("packages", {}).items())
              + f"; machine: {env.get('machine', '?')}."),
    ]


def reproduce_blocks(out: str | Path, state: dict[str, Any]) -> list[Block]:
    """The report of a reproduce run: each table and figure of the paper beside ours, and why they differ."""
    from tinydrive.loop.replay import read_replay
    from tinydrive.nets import MODEL_NAMES
    from tinydrive.nets.costs import model_cost

    out = Path(out)
    blocks: list[Block] = [
        ("h1", "tinydrive reproduce report"),
        ("p", f"The paper's tables and figures on the published recordings (`{state['config']['data']}`), seeds "
              f"{', '.join(map(str, state['config']['seeds']))}. Each table puts the paper's figure beside ours "
              "and says where and why they differ."),
        _stages_table(state),
        ("h2", "Table I: the networks"),
        ("table", ["network", "parameters", "paper: parameters", "MACs (conv + FC)", "paper: MACs", "why they differ"],
         [[m, f"{c.params:,}", f"{c.paper_params:,}", f"{c.macs:,}", f"{1000 * c.paper_kmacs:,.0f}",
           "parameters: the paper rounds to 10; MACs: the paper counts more operations (pooling, bias, "
           "activations, by a profiler); ours count the conv and FC products only"]
          for m in state["config"].get("models", MODEL_NAMES) for c in [model_cost(m)]]),
    ]
    blocks += [("h2", "The published recordings (audit)"),
               ("p", "Rows per split, rows repeating an earlier row of the same split, rows of one split also in "
                     "another (train/test leakage), bad files. The paper reports no audit; where test rows also "
                     "occur in training the report's accuracies are also given on the deduplicated test rows "
                     "(replay table)."),
               _audit_table(_read(out / "audit.json"))]
    quant = _read(out / "quant.json")
    sets = list(quant[0]["float"])
    blocks += [
        ("h2", "Accuracy, float and int8 (docs/results.md, docs/quantization.md)"),
        ("p", "The five networks trained from scratch on the Dset-2.0 + 1.5 + 1.0 training sets (default `fast` "
              "schedule, augmentation), quantized with ranges from the same training splits; mean over the seeds. "
              "The paper gives no float/int8 table; its Fig. 3A accuracy on Dset-1.0 (after its closed loop) is "
              "in the last column."),
        ("table", ["network", "scheme", *[f"{n} float" for n in sets], *[f"{n} int8" for n in sets],
                   "max loss (points)", "flash B", "RAM B", "paper, Dset-1.0"],
         [[r["model"], r["scheme"], *[_pct(r["float"][n], 2) for n in sets], *[_pct(r["int8"][n], 2) for n in sets],
           f"{100 * r['max_loss']:.2f}", f"{r['flash_bytes']:,}", f"{r['ram_bytes']:,}",
           _pct(PAPER_FIG3A_AFTER_LOOP.get(r["model"]))] for r in quant]),
    ]
    manifest = read_replay(out / "replay")
    tests = manifest["config"]["test_sets"]
    rows = []
    for rec in manifest["runs"].values():
        acc = rec["accuracy"]
        rows.append([rec["model"], f"{rec['train_set']} ({rec['phase']})", rec["training_rows"],
                     *[f"{100 * acc[t]['all']['mean']:.1f} ± {100 * acc[t]['all']['std']:.1f}" for t in tests],
                     f"{100 * acc['Dset-2.0']['dedupe']['mean']:.1f} (n={acc['Dset-2.0']['dedupe']['n']})"
                     if "Dset-2.0" in acc else "–",
                     _pct(PAPER_FIG3A_AFTER_LOOP.get(rec["model"])) if rec["train_set"].endswith("+I3") else ""])
    blocks += [
        ("h2", "Fig. 3A on real data: the closed loop replayed on the authors' grown sets (docs/loop.md)"),
        ("p", "Every network trained from scratch on Dset-2.0 and on the authors' own grown sets Dset-2.0+I1, +I2, "
              "+I3 (the frames their loop collected), evaluated on the published tests. The paper's Fig. 3A "
              "reports 78-83 % before its loop and, after it, VNN3 94.1 %, VNN4 97.4 %, LeNet5 98.3 % on Dset-1.0 "
              "(last column, beside the +I3 rows). Ours differ because the grown sets replay only the data, not the "
              "car: the paper's students were trained with its own (unpublished) schedule and evaluated after "
              "deployment; docs/loop.md discusses augmentation and the Dset-1.0 base (`loop replay --base`)."),
        ("table", ["network", "trained on", "rows", *[f"{t} test" for t in tests], "Dset-2.0 test, dedupe",
                   "paper, Dset-1.0 after the loop"], rows),
    ]
    if (out / "link").is_dir():
        from tinydrive.data.published import published_set

        data = state["config"]["data"]
        blocks += link_blocks(out, [(n, out / "link" / n, published_set(n, data)) for n in ("Dset-2.0", "Dset-1.0")],
                              "Sets generated by the track world with `tinydrive sim generate` defaults at 2.0 and "
                              "1.0 ms (seeds 20, 21, as benchmarks/realism.py) against the published ones.")
    blocks += _targets_blocks(out, "int8 accuracy (first seed) on the Dset-1.0 test")
    blocks += _environment_blocks(state)
    return blocks


def write_reproduce_report(out: str | Path, state: dict[str, Any]) -> tuple[Path, Path]:
    """Write the reproduce run's ``report.md`` and ``report.html``; return their paths."""
    return write_report(out, reproduce_blocks(out, state), "tinydrive reproduce report")


__all__ = ["demo_blocks", "render_html", "render_markdown", "reproduce_blocks", "write_demo_report",
           "write_report", "write_reproduce_report"]
