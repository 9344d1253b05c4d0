"""Rendering a report: REPORT.md (headline, margins, sources, method, each claim with its quote, units and
forest plot, TD-Ex branching, aggregates, learning curves) and its tidy tables."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pandas as pd

from discount_jax import experiment as exp_mod
from discount_jax.report import stats
from discount_jax.report.claims import MRP, Part
from discount_jax.report.evidence import HEDGED, NOT_SELECTED, Estimate, PartResult, UnitResult, num, span
from discount_jax.report.reading import IDENTITY, MEASURE_TEXT, SCENARIOS, UNDISCOUNTED
from discount_jax.report.stats import FAILS, HOLDS, JUDGED, NO_DATA, PARTIAL, TOO_FEW, UNFAIR

Figures = dict  # part key / "sources" / "mrp" -> [(path relative to the report, caption)]
REDUCED_SCALE = "paper-500k"  # the one-env scale at a reduced step budget, where the experiments define it


def render(report, figures: Figures) -> str:
    """REPORT.md's text."""
    sections = [_header(report), _headline(report), _margins(report), _sources(report), _method(report),
                _claims(report, figures), _td_ex(report), _aggregates(report), _curves(figures)]  # fmt: skip
    if report.skipped:
        sections.append("## Skipped directories\n\n" + "\n".join(f"- {s}" for s in report.skipped))
    return "\n\n".join(sections) + "\n"


def _header(report) -> str:
    roots = ", ".join(f"`{r}`" for r in report.roots)
    mrp = f"; MRP results from `{report.mrp_source}`" if report.mrp_source else ""
    return "\n".join([
        "# Reproduction report: A Deeper Look at Discounting Mismatch in Actor-Critic Algorithms", "",
        f"Made by discount-jax at commit {report.commit} on {report.date}, from the results in {roots}{mrp}.",
    ])  # fmt: skip


def _headline(report) -> str:
    lines = ["## Headline", "",
             "Each part of a claim is checked per unit (a task, or a (task, γ) pair) by the bootstrap interval of the "
             "difference of two configurations' means against the task's margin δ (see Margins and Method). "
             "Coverage is the paper's units judged out of the paper's; below half, a verdict is at most "
             f"\"{PARTIAL}\". Claims 4–7 rest on TD-based critics and are judged at any envs per run, the `fast` "
             "scale (16 envs per run) included. Claims 1–3, 9 and 10 rest on PPO's MC critic, whose return 16 envs "
             "per run cut to 128 steps (the `fast` scale largely erases claim 1's drop, SPEC §6): they are judged "
             "on one-env runs only (the paper's protocol, or the same at a reduced step budget, labelled), and "
             f"runs at several envs per run read \"{UNFAIR}\".", "",
             "| claim | the paper says | verdict | coverage | runs |", "|---|---|---|---|---|"]  # fmt: skip
    for claim in report.claims:
        for part in claim.parts:
            lines.append(f"| {part.part.key} | {part.part.statement} | **{part.verdict}** | {_coverage(part)} | "
                         f"{_runs(report, part)} |")  # fmt: skip
    return "\n".join(lines)


def _coverage(part: PartResult) -> str:
    judged, total = part.coverage
    what = "with data to select by" if part.part.among else "judged"
    text = f"{judged} of {total} {part.part.unit}s {what}"
    if part.missing and len(part.missing) < len(part.part.units):
        text += f"; missing: {', '.join(part.missing)}"
    return text


def _runs(report, part: PartResult) -> str:
    if part.part.scenario == MRP:
        return "reduced: " + "; ".join(part.scale) if part.scale else ("—" if part.verdict == NO_DATA else "the paper's")
    if not part.protocols:
        return "—"
    labels = [report.protocols[k].label for k in part.protocols]
    extra = [s for s in part.scale if not any(s in label for label in labels)]
    return "; ".join(labels + extra)


def _margins(report) -> str:
    share = f"{report.share:.0%}"
    lines = ["## Margins", "",
             f"δ = {share} of the task's score range, declared once for every unit on that task: the range runs from "
             "the lowest to the highest score of any final-stage run in these results (every configuration and "
             "protocol, diverged runs left out; any point of a run's 10-episode curve, whose first is the untrained "
             "policy's, and its final measure), per scenario. The same references normalise the aggregates. For the "
             "MRP, δ is "
             f"{share} of the span of the mean NRE over every (α, γ) point.", "",
             "| task | scenario | lowest score | highest score | δ | runs |", "|---|---|---|---|---|---|"]  # fmt: skip
    for r in report.ranges.values():
        lines.append(f"| {r.unit_name} | {SCENARIOS[r.scenario].name} | {num(r.low)} | {num(r.high)} | "
                     f"{num(r.margin)} | {r.runs} |")  # fmt: skip
    if report.mrp is not None:
        nre = report.mrp["nre_mean"]
        lines.append(f"| chain MRP | NRE | {nre.min():.3g} | {nre.max():.3g} | "
                     f"{report.share * (nre.max() - nre.min()):.3g} | {len(report.mrp)} points |")  # fmt: skip
    if not report.ranges and report.mrp is None:
        lines.append("| (no results) | | | | | |")
    return "\n".join(lines)


def _sources(report) -> str:
    lines = ["## The results and their protocol", "",
             "| source | experiment | protocol | selection | steps | seeds per configuration | search (pairs × seeds) | "
             "search runs | device | versions | final runs | diverged |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for f in report.facts.values():
        pairs, seeds = (v if v is not None else "?" for v in f["search"])
        lines.append(f"| {f['source']} | {f['experiment']} | {f['protocol_label']} | {f['selection']} | "
                     f"{span(f['steps'])} | {span(sorted(set(f['seeds'])))} | {pairs} × {seeds} | {f['search_runs']} | "
                     f"{f['device']} | {f['versions']} | {f['final_runs']} | {f['diverged']} |")  # fmt: skip
    if not report.facts:
        lines.append("| (no sweep results) | | | | | | | | | | | |")
    return "\n".join(lines)


def _method(report) -> str:
    return "\n".join([
        "## Method", "",
        "- **Runs and configurations**: a configuration is named by its hyper-parameter columns "
        f"({', '.join(IDENTITY)}), not by labels or experiment names; a run several experiments share counts once; "
        "the configurations a claim compares are those of the experiments in `experiments/` that are the paper's "
        "figures. Runs are compared only under one protocol (the trainer's loop sizes, steps per run and env "
        "settings their `config.json` records); where several protocols serve a unit, a fair test of the claim comes "
        "first, then the paper's env settings, the most steps, the fewest differences from the paper's protocol, the "
        "most seeds. Within a protocol, a configuration's final-stage runs at its most common learning rate are used "
        "and the others counted as ignored (`estimates.csv`).",
        f"- **Measures**: per run, the final measure, {MEASURE_TEXT['final']}, and the area measure, "
        f"{MEASURE_TEXT['area']} (on committed results thinned to 100 iterations, over those iterations); undiscounted "
        f"in scenario 1 (claims {SCENARIOS[UNDISCOUNTED].claims}, `selection_return`, `episode_return`), discounted in "
        "scenario 2 (claims 9–10, `selection_discounted_return`, `episode_discounted_return`), both with the original "
        "reward. A run counts for a scenario only if its experiment chose learning rates by that measure. Verdicts "
        "use the final measure; the area measure's verdict stands beside it, and a unit where the two differ is "
        "named.",
        "- **Diverged runs** (`diverged` set at the last row, or a measure that is not finite) score the lowest "
        "finite score of the runs compared on that unit; they are counted per estimate.",
        f"- **Intervals**: per comparison, the 95 % bootstrap interval of the difference of means, "
        f"`scipy.stats.bootstrap` over the two configurations' seeds as independent samples (each resampled within "
        f"itself), BCa with {report.reps:,} resamples (the percentile interval where BCa is undefined), seed "
        f"{report.seed}; the equivalence test reads the 90 % interval of the same resamples. No verdict below "
        f"{stats.MIN_SEEDS} seeds per configuration (\"{TOO_FEW}\"); below {stats.APPROXIMATE_BELOW} the interval is "
        "marked approximate. The MRP keeps no single trials: its interval is the normal one from the means, "
        "standard deviations and trial counts.",
        "- **Rules**: " + "; ".join(text.format(a="A", b="B") for _, text in stats.RULES.values()) + "; otherwise "
        "inconclusive. A unit of several comparisons holds if all hold and does not hold if any does not.",
        "- **Best configurations** are chosen per unit on the search-stage runs at their chosen learning rate "
        "(the highest mean, a diverged run counting as −∞, as the sweep's own choice), and tested on the disjoint "
        "final seeds; where no search-stage runs exist they are chosen on the final runs, and the claim says the "
        "estimate is optimistic. Claim 9's \"those 8\" pairs are likewise those where PPO's search-stage mean lies "
        "above DisPPO's.",
        "- **Counting**: with r units needed among the n judged, a part holds if at least r hold, does not hold if "
        "fewer than r would hold even with every inconclusive unit counted as holding, and is inconclusive otherwise; "
        f"with fewer than half of the paper's units judged it is at most \"{PARTIAL}\". Units beyond the paper's "
        "(other tasks) are judged and counted but not in the coverage. A claim of several parts holds if every part "
        "holds and does not hold if any part does not.",
        "- **Aggregates** (rliable's estimators, in numpy and `scipy.stats.trim_mean`): the interquartile mean of each "
        "side's scores normalised by the task's fixed references (Margins: 0 the lowest score, 1 the highest), and the "
        "probability of improvement P(X > Y) (Mann-Whitney, averaged over units), each with a 95 % stratified-"
        "bootstrap interval (runs resampled within each unit).",
    ])  # fmt: skip


def sweep_command(part: Part) -> str:
    """The `discount-jax sweep` command that would supply a part's runs."""
    if part.one_env:
        scale = REDUCED_SCALE if REDUCED_SCALE in exp_mod.SCALES else "paper"
    else:
        scale = "fast"
    names = ",".join(part.experiments)
    out = f"results/{scale}" + ("" if len(part.experiments) > 1 else f"/{part.experiments[0]}")
    return f"discount-jax sweep {names} --scale {scale} --out {out}"


def _to_supply(part: PartResult) -> str:
    p = part.part
    if p.scenario == MRP:
        return "To supply it: `discount-jax mrp --out results/mrp --trials 10000`."
    protocol = (f"at one env per run (the `paper` scale gives the paper's full {exp_mod.PAPER_STEPS:,} steps)" if p.one_env
                else "at any envs per run")  # fmt: skip
    missing = f" on {', '.join(part.missing)}" if part.missing and len(part.missing) < len(p.units) else ""
    return (f"To supply it{missing}: experiment{'s' if len(p.experiments) > 1 else ''} "
            f"{', '.join(f'`{e}`' for e in p.experiments)}, {protocol}: `{sweep_command(p)}` "
            f"(add `--tasks ...` for some tasks), then `discount-jax report` on its output.")  # fmt: skip


def _claims(report, figures: Figures) -> str:
    blocks = ["## The claims"]
    for claim in report.claims:
        lines = [f"### Claim {claim.number}: {claim.verdict}", "", f"SPEC §8: *{claim.claim.statement}*"]
        for part in claim.parts:
            lines += ["", *_part(report, part, figures)]
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)


def _part(report, part: PartResult, figures: Figures) -> list[str]:
    p = part.part
    lines = [f"#### Claim {p.key}: {p.statement} — {part.verdict}", "", f"> {p.quote}", "",
             f"**{part.verdict}**: {part.summary}. Coverage: {_coverage(part)}.", ""]  # fmt: skip
    lines.append(f"Per {p.unit}: {rule_text(p)}.")
    if p.scenario != MRP:
        lines.append(f"Runs: {_runs(report, part)}." if part.protocols else "")
        if part.scale:
            lines.append("Differs from the paper's protocol and budget: " + "; ".join(part.scale) + ".")
    disagree = [u.unit for u in part.units if u.judged and u.area_verdict in JUDGED and u.area_verdict != u.verdict]
    if disagree:
        lines.append(f"The final and area measures disagree on: {', '.join(disagree)}.")
    shown = [u for u in part.units if u.verdict != NO_DATA or u.detail]
    if any(u.verdict != NO_DATA for u in part.units):
        lines += ["", "| unit | verdict | area measure | comparisons (final measure): A − B = d [95 % interval], δ, "
                      "seeds | notes |", "|---|---|---|---|---|"]  # fmt: skip
        lines += [_unit_row(u) for u in shown]
    for path, caption in figures.get(p.key, []):
        lines += ["", f"![claim {p.key}]({path.as_posix()})", "", f"*{caption}*"]
    if part.verdict in (NO_DATA, PARTIAL, UNFAIR, TOO_FEW) or part.missing:
        lines += ["", _to_supply(part)]
    return _tidy(lines)


def _tidy(lines: list[str]) -> list[str]:
    """Drops empty lines that would double up."""
    out: list[str] = []
    for line in lines:
        if line == "" and (not out or out[-1] == ""):
            continue
        out.append(line)
    return out


def rule_text(part: Part) -> str:
    """The rule of a part's units with the configurations it compares (in scenario 2 without their γ, which is
    the unit's); several comparisons of a unit must all hold."""
    if part.scenario == MRP:
        return stats.RULES["beats"][1].format(a="the NRE at the largest γ", b="the NRE at the smallest γ")
    gamma = part.gammas[0]
    strip = (lambda label: label.replace(f" γ={gamma:g}", "")) if gamma is not None else (lambda label: label)
    comparisons = [(c.rule, strip(c.a.label), strip(c.b.label)) for c in part.comparisons(gamma)]
    if len(comparisons) == 1:
        rule, a, b = comparisons[0]
        return stats.RULES[rule][1].format(a=a, b=b)
    texts = []
    for rule in dict.fromkeys(r for r, _, _ in comparisons):
        pairs = ", ".join(f"({a}, {b})" for r, a, b in comparisons if r == rule)
        texts.append(f"{stats.RULES[rule][1].format(a='A', b='B')}, for (A, B) = {pairs}")
    return "; ".join(texts) + "; the unit holds if every comparison holds"


def _unit_row(u: UnitResult) -> str:
    verdict = f"**{u.verdict}**" if u.verdict in JUDGED else u.verdict
    if u.verdict in (TOO_FEW, UNFAIR, HEDGED) and u.computed:
        verdict += f" (these runs: {u.computed})"
    area = u.area_verdict
    if u.judged and area in JUDGED and area != u.verdict:
        area = f"{area} (**disagrees**)"
    detail = u.detail if u.verdict != NOT_SELECTED else f"not selected: {u.detail}"
    return f"| {u.unit} | {verdict} | {area} | {detail} | {'; '.join(u.notes)} |"


def _td_ex(report) -> str:
    title = "## PPO-TD-Ex: the paper's branching against the reference's (claim 5)"
    modes = report.td_ex_modes
    present = [m for m, part in modes.items() if part.verdict != NO_DATA]
    if len(present) < 2:
        return (f"{title}\n\nBoth experiments `td-ex-1` (the paper's successors of S_t) and `td-ex-1-reference` (the "
                f"reference's, from the state after the main step) are needed for the side-by-side comparison; with "
                f"data: {', '.join(present) or 'neither'}.")  # fmt: skip
    lines = [title, "", "Claim 5's rule in each mode, on each experiment's own runs.", "",
             "| task | " + " | ".join(f"{m} branching" for m in modes) + " |",
             "|---|" + "---|" * len(modes)]  # fmt: skip
    tasks = list(dict.fromkeys(u.unit for part in modes.values() for u in part.units))
    for task in tasks:
        cells = []
        for part in modes.values():
            unit = next((u for u in part.units if u.unit == task), None)
            cells.append(f"**{unit.verdict}**: {unit.detail}" if unit else NO_DATA)
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    lines.append("")
    for mode, part in modes.items():
        appears = {HOLDS: "appears", FAILS: "does not appear"}.get(part.verdict, f"is {part.verdict}")
        lines.append(f"- {mode} branching: the drop at γ_C = 1 {appears} ({part.summary})")
    return "\n".join(lines)


def _aggregates(report) -> str:
    lines = ["## Aggregates across units", "",
             "Interquartile means of scores normalised by each task's fixed references (Margins) and the probability "
             "of improvement, each with its 95 % stratified-bootstrap interval (see Method).", "",
             "| comparison | X | Y | units | IQM of X | IQM of Y | P(X > Y) |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    notes = []
    if all(isinstance(a, str) for a in report.aggregates):
        lines = lines[:-2]
    for a in report.aggregates:
        if isinstance(a, str):
            notes.append(f"- {a}")
            continue
        kind = "(task, γ) pairs" if a.per_pair else "tasks"
        lines.append(f"| {a.comparison} | {a.x} | {a.y} | {len(a.units)} {kind} | {_interval(a.iqm_x)} | "
                     f"{_interval(a.iqm_y)} | {_interval(a.improvement)} |")  # fmt: skip
    return "\n".join(lines + ([""] + notes if notes else []))


def _curves(figures: Figures) -> str:
    shown = [f"![{path.stem}]({path.as_posix()})\n\n*{caption}*" for path, caption in figures.get("sources", [])
             + figures.get("mrp", [])]  # fmt: skip
    return "## Learning curves and the MRP\n\n" + ("\n\n".join(shown) if shown else "No figures drawn.")


def _interval(value: tuple[float, float, float]) -> str:
    return f"{value[0]:.2f} [{value[1]:.2f}, {value[2]:.2f}]"


# ---------------------------------------------------------------- the tables


def claims_table(report) -> pd.DataFrame:
    """One row per (claim, part, unit): its verdicts, coverage, protocol and what it compared."""
    rows = []
    for claim in report.claims:
        for part in claim.parts:
            base = dict(claim=claim.number, claim_verdict=claim.verdict, part=part.part.key, part_verdict=part.verdict,
                        coverage=_coverage(part))  # fmt: skip
            for u in part.units or [UnitResult("", NO_DATA, NO_DATA, part.summary)]:
                protocol = report.protocols[u.protocol].label if u.protocol in report.protocols else ""
                rows.append({**base, "unit": u.unit, "verdict": u.verdict, "area_verdict": u.area_verdict,
                             "computed": u.computed, "paper_unit": u.paper, "protocol": protocol, "detail": u.detail,
                             "notes": "; ".join(u.notes)})  # fmt: skip
    return pd.DataFrame(rows)


def differences_table(report) -> pd.DataFrame:
    """One row per (part, unit, comparison, measure): the difference, its intervals, δ, seeds, verdict."""
    rows = []
    for claim in report.claims:
        for part in claim.parts:
            for u in part.units:
                for j in u.comparisons:
                    for measure, d, verdict in (("final", j.final, j.verdict), ("area", j.area, j.area_verdict)):
                        if d is None:
                            continue
                        rows.append(dict(claim=claim.number, part=part.part.key, unit=u.unit, rule=j.rule,
                                         measure=measure, verdict=verdict, unit_verdict=u.verdict, chosen=j.chosen,
                                         **dataclasses.asdict(d)))  # fmt: skip
    columns = ["claim", "part", "unit", "rule", "measure", "verdict", "unit_verdict", "chosen",
               *(f.name for f in dataclasses.fields(stats.Difference))]  # fmt: skip
    return pd.DataFrame(rows, columns=columns)


def estimates_table(report) -> pd.DataFrame:
    """One row per (part, unit, configuration) behind a verdict: means, runs, learning rates, origin."""
    rows = []
    for claim in report.claims:
        for part in claim.parts:
            for u in part.units:
                for e in u.estimates:
                    rows.append(dict(claim=claim.number, part=part.part.key, unit=u.unit, **dataclasses.asdict(e)))
    columns = ["claim", "part", "unit", *(f.name for f in dataclasses.fields(Estimate))]
    table = pd.DataFrame(rows, columns=columns)
    table["sources"] = table["sources"].map(";".join)
    return table


def relative(figures: dict[str, list[tuple[Path, str]]], out: Path) -> Figures:
    return {k: [(p.relative_to(out), c) for p, c in v] for k, v in figures.items()}

