"""The reproduction campaign: its plan covers every claim at the protocol the claim needs, its estimates follow
the cost model, and a job's committed files rebuild a sweep that resumes to the uninterrupted results."""

import json

import pandas as pd
import pytest

from discount_jax import campaign, cli, experiment as E, plan, results, runner, sweep
from test_sweep import EXPERIMENT_FILE, SCALE  # noqa: F401 - the probe experiment and its tiny scale


def test_every_claim_has_jobs_on_ant_and_halfcheetah_at_the_protocol_it_needs_before_any_other_task():
    jobs = campaign.jobs()
    names = [j.name for j in jobs]
    assert len(names) == len(set(names))
    for claim, (scale, experiments) in campaign.CLAIMS.items():
        for task in ("ant", "halfcheetah"):
            assert any(j.scale == scale and j.task == task and claim in j.claims for j in jobs), (claim, task)
    # TD-based claims at fast; claims on PPO's MC critic at the one-env protocol (SPEC §6).
    assert {c for c, (s, _) in campaign.CLAIMS.items() if s == "fast"} == {"4", "5", "6", "7"}
    assert E.get_scale(campaign.ONE_ENV_SCALE).num_envs == 1 and E.get_scale("fast").num_envs == 16
    first = [j.task in campaign.FIRST_TASKS for j in jobs]
    assert first == sorted(first, reverse=True)  # ant and halfcheetah first
    tier = [j for j in jobs if j.task in campaign.FIRST_TASKS]
    fast = [j.scale == "fast" for j in tier]
    assert fast == sorted(fast, reverse=True)  # within a tier, fast jobs (one call a stage) first
    # Every paper figure is a job's experiment or covered by one's runs.
    experiments = {j.experiment for j in jobs} | set(campaign.COVERED)
    assert set(E.paper_experiments()) - experiments == {"td-ex-0.995"}


def test_parts_cover_each_experiment_once_and_keep_every_stage_within_the_state_budget():
    assert campaign.measure_state_bytes("ant") == campaign.STATE_BYTES["ant"]  # the table is the code's
    covered: dict[tuple, list[int]] = {}
    for job in campaign.jobs():
        experiment = job.experiment_part()
        scale = E.with_options(E.get_scale(job.scale), start_pool=0)
        runs = max(campaign.stage_runs(experiment, scale).values())
        state = runs * campaign.state_bytes(plan.static_for(experiment, scale, job.task))
        assert state <= campaign.STATE_BUDGET or len(experiment.configs) == 1, job.name
        whole = E.load_experiment(job.experiment).configs
        covered.setdefault((job.scale, job.experiment, job.task), []).extend(job.configs or range(len(whole)))
        assert "--start-pool" in job.sweep_args() and job.sweep_args()[job.sweep_args().index("--start-pool") + 1] == "0"
    for (_, name, _), positions in covered.items():
        assert positions == list(range(len(E.load_experiment(name).configs)))
    fhtd = [j for j in campaign.jobs() if j.experiment == "fhtd-p2" and j.task == "ant"]
    assert len(fhtd) == 7 and fhtd[0].name == "fast-fhtd-p2-ant-c0" and fhtd[0].path.name == "c0"


def test_the_stage_sizes_are_those_of_the_programs_a_sweep_plans():
    for job in campaign.jobs()[:: 7]:
        experiment, scale = job.experiment_part(), E.get_scale(job.scale)
        chosen = {(c.label, f): scale.lr_grid[0] for c in experiment.configs for f in experiment.flips}
        for stage, (runs, iterations, steps, n_max, h_max) in campaign._stage_runs(job).items():
            program = plan.plan_stage(experiment, scale, job.task, stage, chosen)
            assert (runs, iterations, steps, n_max, h_max) == (len(program.runs), program.static.num_iterations,
                                                              program.static.rollout_length, program.static.n_max,
                                                              program.static.h_max)  # fmt: skip


def test_a_stage_is_priced_at_the_envs_it_steps_at_once_from_the_measured_costs():
    costs = pd.DataFrame(dict(task=["ant", "ant"], impl=["jax", "jax"], runs=[100, 1100], rollout_ms=[2.0, 3.0],
                              learn_ms=[40.0, 140.0]))  # fmt: skip
    rates = campaign.cost_rates(costs, "jax")
    # fast: 120 runs x 16 envs x (1 + 4 successors) = 9,600 envs stepped at once, past the largest measured
    # size: 3 ms + 1 ms per 1,000 more; learning at 120 runs: 40 + 0.1 x 20 = 42 ms.
    step_ms, learn_ms = 3.0 + (9600 - 1100) / 1000, 42.0
    assert campaign.stage_seconds(rates, "ant", 120, 4, E.get_scale("fast")) == pytest.approx(
        977 * (128 * step_ms + learn_ms) / 1e3)
    one_env = E.get_scale(campaign.ONE_ENV_SCALE)  # 150 runs of one env: 2.05 ms, learning 45 ms
    assert campaign.stage_seconds(rates, "ant", 150, 0, one_env) == pytest.approx(245 * (2048 * 2.05 + 45) / 1e3)
    assert campaign.stage_seconds(rates, "hopper", 150, 0, one_env) is None  # no rates, no proxy measured
    assert campaign.cost_rates(costs.iloc[:1], "jax") == {}  # one size gives no slope


def test_next_jobs_puts_jobs_in_flight_first_and_skips_warp_without_it(tmp_path):
    pending = campaign.pending(tmp_path)
    assert pending == campaign.jobs()  # nothing committed: every job is to do
    later = [j for j in pending if j.impl == "jax"][3]
    chosen = campaign.next_jobs(tmp_path, 2, in_flight=[later.name], warp=False)
    assert chosen[0] == later and len(chosen) == 2 and all(j.impl == "jax" for j in chosen)
    assert campaign.next_jobs(tmp_path, 1)[0] == pending[0]
    many = campaign.next_jobs(tmp_path, 12)
    assert len(many) == 12 and [j.impl for j in many].count("warp") == 1  # one warp program a call
    with pytest.raises(ValueError, match="unknown campaign job 'nope'"):
        campaign.next_jobs(tmp_path, 1, in_flight=["nope"])


def test_a_job_committed_after_its_search_resumes_from_the_committed_files_to_the_uninterrupted_results(
    tmp_path, monkeypatch
):
    path = tmp_path / "probe_discounted.py"
    path.write_text(EXPERIMENT_FILE)
    experiment = E.load_experiment(str(path))
    job = campaign.Job("tiny", experiment.name, "probe", claims=())
    root = tmp_path / "reproduction"
    full = tmp_path / "full"
    sweep.run_sweeps([experiment], "tiny", full, scale=SCALE, progress=False, plot=False)

    gpu = tmp_path / "gpu-call-1"  # a call that finishes the search and is cut inside the final stage
    with pytest.raises(runner.SweepInterrupted):
        sweep.run_sweeps([experiment], "tiny", gpu, scale=SCALE, progress=False, plot=False, stop_after=("probe-final", 1))
    assert campaign.ingest(root, job, gpu, commit="abc123") == ["search"]
    committed = root / job.path
    timing = json.loads((committed / "stages" / "probe-search.json").read_text())
    assert timing["commit"] == "abc123" and timing["calls"][0]["device"]["platform"] == "cpu"
    state = campaign.job_state(root, job)
    assert state["search"] is not None and state["final"] is None and not state["done"]

    fresh = tmp_path / "gpu-call-2"  # another machine: only the committed files
    assert campaign.restore_sweep(root, job, fresh)
    sweep.run_sweeps([experiment], "tiny", fresh, scale=SCALE, progress=False, plot=False, resume=True)
    assert campaign.ingest(root, job, fresh, commit="def456") == ["final", "results"]
    assert campaign.job_state(root, job)["done"]
    pd.testing.assert_frame_equal(pd.read_csv(committed / "results.csv.gz"), pd.read_csv(full / "results.csv"))
    assert campaign.ingest(root, job, fresh, commit="def456") == []  # nothing newly finished
    other = campaign.Job("tiny", "ppo-gamma", "probe", claims=())
    with pytest.raises(ValueError, match="not the job tiny-ppo-gamma-probe"):
        campaign.ingest(root, other, fresh, commit="x")


def test_campaign_status_prints_every_job_and_next_the_sweeps_to_run(tmp_path, capsys):
    assert cli.main(["campaign", "status", "--root", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert len([line for line in out.splitlines() if line.rstrip().endswith("to do")]) == len(campaign.jobs())
    assert "GPU-hours" in out and "paper-500k" in out
    assert cli.main(["campaign", "next", "--root", str(tmp_path), "--count", "2", "--no-warp"]) == 0
    lines = capsys.readouterr().out.splitlines()
    expected = campaign.next_jobs(tmp_path, 2, warp=False)
    assert [line.split() for line in lines] == [[j.name, *j.sweep_args()] for j in expected]
    first = expected[0].sweep_args()
    assert first[:8] == ["sweep", "td-ex-0.99", "--scale", "fast", "--tasks", "ant", "--start-pool", "0"]
    assert first[8] == "--configs" and first[9] == ",".join(map(str, expected[0].configs))  # td-ex-0.99 on ant in parts


def test_a_job_whose_state_waits_in_flight_says_so_until_it_is_done(tmp_path):
    first, second = campaign.jobs()[:2]
    (tmp_path / campaign.IN_FLIGHT).mkdir()
    (tmp_path / campaign.IN_FLIGHT / f"{first.name}.tar.xz.aa").write_bytes(b"x")
    (tmp_path / campaign.IN_FLIGHT / f"{second.name}.tar.xz.ab").write_bytes(b"x")  # not a pack's first piece
    states = campaign.job_table(campaign.plan_table(tmp_path, [first, second])).state.tolist()
    assert states == ["to do, in flight", "to do"]


def test_a_stage_costs_each_calls_time_over_the_programs_that_shared_the_device_in_it(tmp_path):
    sweep = tmp_path / "sweep"
    (sweep / "stages").mkdir(parents=True)
    (sweep / "checkpoints" / "ant-final").mkdir(parents=True)
    search = {"calls": [{"compile_s": 50.0, "run_s": 350.0}, {"compile_s": 10.0, "run_s": 290.0}]}
    results.atomic_write_json(sweep / "stages" / "ant-search.json", search)
    results.atomic_write_json(sweep / "checkpoints" / "ant-final" / "calls.json", {"calls": [{"compile_s": 0.0, "run_s": 60.0}]})
    assert campaign.gpu_seconds(search) == 700.0  # unmarked: whole
    campaign.mark_programs(sweep, 2)
    search = json.loads((sweep / "stages" / "ant-search.json").read_text())
    assert campaign.gpu_seconds(search) == 350.0
    search["calls"].append({"compile_s": 30.0, "run_s": 270.0})  # a later call, beside two others
    results.atomic_write_json(sweep / "stages" / "ant-search.json", search)
    campaign.mark_programs(sweep, 3)
    marked = json.loads((sweep / "stages" / "ant-search.json").read_text())["calls"]
    assert [c["programs"] for c in marked] == [2, 2, 3]  # an earlier call keeps its own share
    assert campaign.gpu_seconds({"calls": marked}) == 450.0
    final = json.loads((sweep / "checkpoints" / "ant-final" / "calls.json").read_text())
    assert final["calls"][0]["programs"] == 2  # marked by the call it was made in
    assert campaign.gpu_seconds({"total_compile_s": 5.0, "total_run_s": 55.0}) == 60.0  # no call records
