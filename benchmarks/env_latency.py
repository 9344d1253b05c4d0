#!/usr/bin/env python3
"""Where the time of one Brax/MJX env step goes on the GPU, and which levers cut it (issue 7).

One script, several roles:

  python benchmarks/env_latency.py --out DIR            # full run (meant for one GPU)
  python benchmarks/env_latency.py --quick --out DIR    # tiny sizes, runs on the CPU (debugging)
  python benchmarks/env_latency.py --fidelity --out DIR # 1000-step trajectory divergence of the
                                                        # physics-changing options (any device; CPU ok)

The driver (full/quick run):
  1. checks which XLA flag sets this jaxlib accepts, each in its own subprocess (an unknown
     flag aborts the process);
  2. starts one worker process per lever group ("flag set" or "backends"); all workers trace and
     compile their programs concurrently (threads inside a worker, processes across workers), with
     HLO dumps of the batch-1 programs, then wait at a barrier;
  3. lets the workers time their programs ONE AT A TIME (nothing else compiles or runs on the GPU
     meanwhile), in priority order, until a global deadline;
  4. runs N copies of one program in N processes at once (shared GPU) and compares aggregate
     env-steps/s with one process alone;
  5. writes env_latency.json and env_latency.md (plus a tarball of HLO summaries) to --out.

A timed program is jit(scan over T env steps of vmap(env.step)) with a precomputed random action
sequence (uniform in [-1, 1]); warm-up call excluded, block_until_ready, median of repeats,
reported per env step (= n_frames physics steps) for the whole batch.
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
import datetime
import glob
import json
import os
import re
import shutil
import subprocess
import sys
import tarfile
import time

HERE = os.path.abspath(__file__)

# ----------------------------------------------------------------------------------------------
# Physics option variants (applied with sys.tree_replace on top of Brax's env defaults).
# 'default' = exactly what brax.envs.get_environment(task, backend) builds.
# ----------------------------------------------------------------------------------------------
OPT_VARIANTS = {
    'default': {},
    # solver iterations / line-search iterations, as Brax already uses for ant and humanoid
    'it1_ls4': {'opt.iterations': 1, 'opt.ls_iterations': 4},
    # ... plus Brax's ant/humanoid disable flag (no implicit Euler damping)
    'it1_ls4_noeulerdamp': {'opt.iterations': 1, 'opt.ls_iterations': 4,
                            'opt.disableflags': 'EULERDAMP'},
    'it4_ls4': {'opt.iterations': 4, 'opt.ls_iterations': 4},
    'it1_ls8': {'opt.iterations': 1, 'opt.ls_iterations': 8},
    'it2_ls8': {'opt.iterations': 2, 'opt.ls_iterations': 8},
    'it1_ls1': {'opt.iterations': 1, 'opt.ls_iterations': 1},
    'it4_ls1': {'opt.iterations': 4, 'opt.ls_iterations': 1},
    'it4_ls2': {'opt.iterations': 4, 'opt.ls_iterations': 2},
    'it4_ls3': {'opt.iterations': 4, 'opt.ls_iterations': 3},
    'it4_ls6': {'opt.iterations': 4, 'opt.ls_iterations': 6},
    'it3_ls4': {'opt.iterations': 3, 'opt.ls_iterations': 4},
    'it2_ls4': {'opt.iterations': 2, 'opt.ls_iterations': 4},
}

# XLA flag sets. Each is tried in a subprocess first; alternatives are tried in order and the
# first that the installed jaxlib accepts is used.
FLAG_SETS = {
    'default': [''],
    'cmdbuf_while': ['--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL',
                     '--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,'
                     'WHILE,CONDITIONAL'],
    'cmdbuf_off': ['--xla_gpu_enable_command_buffer='],
    'cmdbuf_while_unroll': ['--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL '
                            '--xla_gpu_command_buffer_unroll_loops=true',
                            '--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,'
                            'CUDNN,WHILE,CONDITIONAL --xla_gpu_command_buffer_unroll_loops=true'],
    'excl_lock': ['--xla_gpu_require_exclusive_lock=true'],
}


def log(*a):
    print(f'[{time.strftime("%H:%M:%S")}]', *a, flush=True)


# ----------------------------------------------------------------------------------------------
# Plans
# ----------------------------------------------------------------------------------------------
def P(task, batch, opt='default', backend='mjx', vmap=True):
    """One timed program; vmap=False (batch 1 only) steps one env without vmap."""
    d = {'task': task, 'backend': backend, 'opt': opt, 'batch': batch}
    if not vmap:
        assert batch == 1
        d['vmap'] = False
    return d


def make_plan(quick: bool, plan_name: str = 'gpu'):
    """Worker groups in timing-priority order."""
    if plan_name == 'cpu':  # what a 2-core CPU can do in a few minutes (no GPU levers)
        hc = 'halfcheetah'
        return {
            'T': 40,
            'groups': [
                {'name': 'default', 'flags': 'default', 'micro': True, 'programs': [
                    P(hc, 1), P(hc, 1, 'it4_ls4'), P(hc, 1, 'it1_ls4'),
                    P(hc, 1, 'it1_ls4_noeulerdamp'), P(hc, 1, vmap=False),
                    P(hc, 1, 'it4_ls4', vmap=False), P(hc, 1, 'it1_ls4', vmap=False),
                    P(hc, 150), P(hc, 150, 'it4_ls4'), P(hc, 150, 'it1_ls4'),
                    P('ant', 1), P('humanoid', 1), P('hopper', 1), P('hopper', 1, 'it4_ls4'),
                    P('walker2d', 1), P('walker2d', 1, 'it4_ls4')]},
                {'name': 'backends', 'flags': 'default', 'micro': False, 'programs': [
                    P(t, 1, backend=b) for b in ('generalized', 'positional', 'spring')
                    for t in (hc, 'ant', 'humanoid')]},
            ],
            'multiproc': [],
        }
    if plan_name == 'gpu-core':  # the levers that matter most, in about four minutes of one GPU
        hc = 'halfcheetah'
        return {
            'T': 32,
            'groups': [
                {'name': 'default', 'flags': 'default', 'micro': True, 'programs': [
                    P(hc, 1050), P(hc, 1), P(hc, 1050, 'it1_ls4'), P(hc, 1, 'it1_ls4'),
                    P(hc, 1050, 'it4_ls4'), P('humanoid', 1050), P('ant', 1050)]},
                {'name': 'cmdbuf_while', 'flags': 'cmdbuf_while', 'micro': True, 'programs': [
                    P(hc, 1050), P(hc, 1), P('humanoid', 1050), P(hc, 1050, 'it1_ls4')]},
                {'name': 'backends', 'flags': 'default', 'micro': False, 'programs': [
                    P(hc, 1050, backend='spring'), P(hc, 1050, backend='generalized')]},
            ],
            'multiproc': [{'flags': 'default', 'program': P(hc, 1050), 'nproc': 4}],
        }
    if plan_name == 'gpu-next':  # after gpu-core: do command buffers help at all, and the per-task table
        hc = 'halfcheetah'
        return {
            'T': 32,
            'groups': [
                {'name': 'default', 'flags': 'default', 'micro': False, 'programs': [
                    P(hc, 1050, 'it1_ls4'), P('ant', 1050), P('humanoid', 1050), P('ant', 1),
                    P('humanoid', 1), P('ant', 150), P('humanoid', 150), P(hc, 150),
                    P(hc, 1050, 'it4_ls3'), P(hc, 1050, 'it4_ls2')]},
                {'name': 'cmdbuf_off', 'flags': 'cmdbuf_off', 'micro': False, 'programs': [
                    P(hc, 1050, 'it1_ls4'), P('ant', 1050), P('humanoid', 1050)]},
                {'name': 'cmdbuf_while_unroll', 'flags': 'cmdbuf_while_unroll', 'micro': False,
                 'programs': [P(hc, 1050, 'it1_ls4'), P('ant', 1050), P('humanoid', 1050)]},
            ],
            'multiproc': [],
        }
    if quick:
        core = [P('halfcheetah', 4), P('halfcheetah', 1), P('halfcheetah', 4, 'it1_ls4')]
        return {
            'T': 4,
            'groups': [
                {'name': 'default', 'flags': 'default', 'programs': core + [P('ant', 4)],
                 'micro': True},
                {'name': 'cmdbuf_while', 'flags': 'cmdbuf_while', 'programs': core[:2],
                 'micro': True},
                {'name': 'backends', 'flags': 'default',
                 'programs': [P('halfcheetah', 4, backend='spring')], 'micro': False},
            ],
            'multiproc': [{'flags': 'default', 'program': P('halfcheetah', 4), 'nproc': 2}],
        }
    hc = 'halfcheetah'
    core = [P(hc, 1050), P(hc, 1), P('humanoid', 1050), P('humanoid', 1),
            P('ant', 1050), P('ant', 1)]
    hc_opts = [P(hc, 1050, 'it4_ls4'), P(hc, 1, 'it4_ls4'), P(hc, 1050, 'it1_ls4'),
               P(hc, 1, 'it1_ls4')]
    extra = [P(hc, 150), P('hopper', 1050), P('hopper', 1050, 'it4_ls4'),
             P(hc, 1, vmap=False), P(hc, 1, 'it4_ls4', vmap=False)]
    be = [P(t, 1050, backend=b) for b in ('generalized', 'positional', 'spring')
          for t in (hc, 'ant', 'humanoid')]
    return {
        'T': 50,
        'groups': [
            {'name': 'default', 'flags': 'default', 'programs': core + hc_opts + extra,
             'micro': True},
            {'name': 'cmdbuf_while', 'flags': 'cmdbuf_while', 'programs': core + hc_opts + extra,
             'micro': True},
            {'name': 'cmdbuf_off', 'flags': 'cmdbuf_off', 'programs': core[:4], 'micro': True},
            {'name': 'backends', 'flags': 'default', 'programs': be, 'micro': False},
            {'name': 'cmdbuf_while_unroll', 'flags': 'cmdbuf_while_unroll',
             'programs': [P(hc, 1050), P('humanoid', 1050)], 'micro': False},
        ],
        'multiproc': [{'flags': 'default', 'program': P(hc, 1050), 'nproc': 4},
                      {'flags': 'cmdbuf_while', 'program': P(hc, 1050), 'nproc': 4}],
    }


def prog_name(p, T):
    nv = '' if p.get('vmap', True) else 'nv'
    return f"run_{p['task']}_{p['backend']}_{p['opt']}_B{p['batch']}{nv}_T{T}"


# ----------------------------------------------------------------------------------------------
# Env construction and programs (imported lazily: the driver never imports jax)
# ----------------------------------------------------------------------------------------------
def make_env(task, backend='mjx', opt='default'):
    from brax import envs
    import mujoco
    env = envs.get_environment(task, backend=backend)
    repl = dict(OPT_VARIANTS[opt])
    if repl:
        assert backend == 'mjx', 'opt variants are for the mjx backend'
        if repl.get('opt.disableflags') == 'EULERDAMP':
            repl['opt.disableflags'] = (int(env.sys.opt.disableflags)
                                        | int(mujoco.mjtDisableBit.mjDSBL_EULERDAMP))
        env.sys = env.sys.tree_replace(repl)
    return env


def env_info(env):
    s = env.sys
    d = {'n_frames': int(env._n_frames), 'dt_env': float(env.dt), 'nq': int(s.nq),
         'nu': int(s.nu), 'ngeom': int(s.ngeom)}
    try:
        o = s.opt
        d.update(iterations=int(o.iterations), ls_iterations=int(o.ls_iterations),
                 solver=int(o.solver), disableflags=int(o.disableflags),
                 timestep=float(o.timestep))
    except Exception:  # pylint: disable=broad-except
        pass
    return d


def build_program(env, B, T, name, seed=0, vmap=True):
    import jax
    import jax.numpy as jp

    keys = jax.random.split(jax.random.PRNGKey(seed), B)
    if vmap:
        state_shape = jax.eval_shape(jax.vmap(env.reset), keys)
        acts_shape = jax.ShapeDtypeStruct((T, B, env.action_size), jp.float32)
        step = jax.vmap(env.step)
    else:
        state_shape = jax.eval_shape(env.reset, keys[0])
        acts_shape = jax.ShapeDtypeStruct((T, env.action_size), jp.float32)
        step = env.step

    def run(state, acts):
        def body(s, a):
            return step(s, a), None
        return jax.lax.scan(body, state, acts)[0]

    run.__name__ = name
    lowered = jax.jit(run).lower(state_shape, acts_shape)
    return lowered, keys


# ----------------------------------------------------------------------------------------------
# HLO analysis (optimized HLO text dumped by XLA): kernels and host syncs per env step
# ----------------------------------------------------------------------------------------------
_NO_KERNEL = {'parameter', 'constant', 'get-tuple-element', 'tuple', 'bitcast', 'after-all',
              'opt-barrier', 'partition-id', 'replica-id', 'add-dependency', 'domain',
              'copy-done', 'send-done', 'recv-done', 'async-done'}
_INSTR = re.compile(r'^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=\s*(.*?)\s([a-z][a-z0-9\-]*)\((.*)$')
_COMP = re.compile(r'^(ENTRY\s+)?%?([\w.\-]+)\s.*\{\s*$')


def parse_hlo(text):
    comps, entry, cur = {}, None, None
    for line in text.splitlines():
        if cur is None:
            m = _COMP.match(line)
            if m and not line.startswith('HloModule'):
                cur = m.group(2)
                comps[cur] = []
                if m.group(1):
                    entry = cur
            continue
        if line.startswith('}'):
            cur = None
            continue
        m = _INSTR.match(line)
        if m:
            comps[cur].append((m.group(3), m.group(4)))
    return comps, entry


def _attr(rest, key):
    m = re.search(key + r'=%?([\w.\-]+)', rest)
    return m.group(1) if m else None


def find_outer_scan(comps, entry, T):
    """(computation, body, condition) of the T-trip while reached from ENTRY through calls, not
    through other loops' bodies; None if there is none."""
    todo, seen = [entry], set()
    while todo:
        cname = todo.pop(0)
        if cname in seen or cname not in comps:
            continue
        seen.add(cname)
        for op, rest in comps[cname]:
            if op == 'while' and f'"known_trip_count":{{"n":"{T}"}}' in rest:
                return cname, _attr(rest, 'body'), _attr(rest, 'condition')
            if op in ('call', 'async-start'):
                todo.append(_attr(rest, 'to_apply') or _attr(rest, 'calls'))
    return None


def analyse_hlo(text, T, dyn_trip):
    """Counts per env step (body of the T-trip scan) with dynamic whiles at dyn_trip iterations."""
    comps, entry = parse_hlo(text)
    memo = {}

    def cost(cname, in_cb=False):
        key = (cname, in_cb)
        if key in memo:
            return memo[key]
        c = dict(kernels=0, syncs=0, cmdbuf_launches=0, dyn_whiles=0, whiles=0, conds=0,
                 custom_calls=0)
        for op, rest in comps.get(cname, []):
            if op in _NO_KERNEL:
                continue
            if op == 'while':
                body, cond = _attr(rest, 'body'), _attr(rest, 'condition')
                m = re.search(r'"known_trip_count":\{"n":"(\d+)"\}', rest)
                n = int(m.group(1)) if m else dyn_trip
                cb, cc = cost(body, in_cb), cost(cond, in_cb)
                for k in c:
                    c[k] += n * cb[k] + (0 if m else (n + 1) * cc[k])
                c['whiles'] += 1
                if not m:
                    c['dyn_whiles'] += 1
                    if not in_cb:
                        c['syncs'] += n + 1
                continue
            if op == 'conditional':
                names = re.findall(r'%([\w.\-]+)', rest.split('branch_computations=')[-1]
                                   .split('}')[0]) if 'branch_computations' in rest else \
                    [x for x in (_attr(rest, 'true_computation'),
                                 _attr(rest, 'false_computation')) if x]
                best = None
                for b in names:
                    cb = cost(b, in_cb)
                    if best is None or cb['kernels'] > best['kernels']:
                        best = cb
                if best:
                    for k in c:
                        c[k] += best[k]
                c['conds'] += 1
                if not in_cb:
                    c['syncs'] += 1
                continue
            if op in ('call', 'async-start'):
                tgt = _attr(rest, 'to_apply') or _attr(rest, 'calls')
                is_cb = bool(tgt and 'command_buffer' in tgt)
                cb = cost(tgt, in_cb or is_cb) if tgt in comps else None
                if cb:
                    for k in c:
                        c[k] += cb[k]
                if is_cb and not in_cb:
                    c['cmdbuf_launches'] += 1
                continue
            if op == 'custom-call':
                c['custom_calls'] += 1
            c['kernels'] += 1
        memo[key] = c
        return c

    outer = find_outer_scan(comps, entry, T)
    static = dict(computations=len(comps),
                  fusions=sum(op == 'fusion' for v in comps.values() for op, _ in v),
                  whiles=sum(op == 'while' for v in comps.values() for op, _ in v),
                  conditionals=sum(op == 'conditional' for v in comps.values() for op, _ in v),
                  custom_calls=sum(op == 'custom-call' for v in comps.values() for op, _ in v),
                  cmdbuf_computations=sum('command_buffer' in k for k in comps))
    res = {'static': static, 'dyn_trip_assumed': dyn_trip}
    if outer:
        body = cost(outer[1])
        res['per_env_step'] = body
        res['outer_scan_found'] = True
        if dyn_trip != 1:
            memo.clear()
            dyn_trip, keep = 1, dyn_trip
            res['per_env_step_dyn1'] = cost(outer[1])
            dyn_trip = keep
    else:
        tot = cost(entry)
        res['per_env_step'] = {k: v / T for k, v in tot.items()}
        res['outer_scan_found'] = False
    # is the outer scan itself inside a command buffer?
    res['outer_in_cmdbuf'] = bool(outer and 'command_buffer' in outer[0])
    return res


def find_dump(dump_dir, name):
    pats = glob.glob(os.path.join(dump_dir, f'*{name}*after_optimizations.txt'))
    pats = [p for p in pats if 'buffer-assignment' not in p and 'memory-usage' not in p]
    return sorted(pats)[-1] if pats else None


# ----------------------------------------------------------------------------------------------
# Worker
# ----------------------------------------------------------------------------------------------
def micro_programs():
    import jax
    import jax.numpy as jp

    def dyn_while(x, n):
        return jax.lax.while_loop(lambda c: c[0] < n,
                                  lambda c: (c[0] + 1, c[1] * 0.999 + 0.001), (0, x))[1]

    def static_loop(x):
        return jax.lax.fori_loop(0, 2000, lambda i, x: x * 0.999 + 0.001, x)

    x = jp.ones((1024,), jp.float32)
    n = jp.int32(2000)
    return {'dyn_while_2000': (jax.jit(dyn_while).lower(x, n), (x, n), 2000),
            'static_fori_2000': (jax.jit(static_loop).lower(x), (x,), 2000)}


def time_fn(fn, args, budget_s, max_reps=5, min_reps=2):
    import jax
    t0 = time.perf_counter()
    out = fn(*args)
    jax.block_until_ready(out)
    warm = time.perf_counter() - t0
    reps = int(max(min_reps, min(max_reps, budget_s // max(warm, 1e-6))))
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        out = fn(*args)
        jax.block_until_ready(out)
        ts.append(time.perf_counter() - t0)
    return warm, ts, out


def worker_main(spec_path):
    spec = json.load(open(spec_path))
    ctrl, name, T = spec['ctrl'], spec['name'], spec['T']
    res = {'name': name, 'flags': os.environ.get('XLA_FLAGS', ''), 'programs': [], 'micro': {},
           'errors': []}

    def save():
        with open(os.path.join(ctrl, f'res_{name}.json'), 'w') as f:
            json.dump(res, f, indent=1)

    t_start = time.time()
    import numpy as np
    import jax
    import jax.numpy as jp
    res['device'] = str(jax.devices()[0].device_kind)
    res['t_import'] = time.time() - t_start
    log(name, 'jax', jax.__version__, res['device'])

    envs_cache, items = {}, []
    for p in spec['programs']:
        key = (p['task'], p['backend'], p['opt'])
        rec = dict(p, name=prog_name(p, T), T=T)
        try:
            if key not in envs_cache:
                envs_cache[key] = make_env(*key)
            env = envs_cache[key]
            rec['env'] = env_info(env)
            t0 = time.time()
            lowered, keys = build_program(env, p['batch'], T, rec['name'],
                                          vmap=p.get('vmap', True))
            rec['t_lower'] = time.time() - t0
            items.append((rec, env, lowered, keys))
        except Exception as e:  # pylint: disable=broad-except
            rec['error'] = f'lower: {type(e).__name__}: {e}'[:500]
        res['programs'].append(rec)
    micro = micro_programs() if spec.get('micro') else {}
    log(name, f'lowered {len(items)} programs in {time.time() - t_start:.1f}s')

    def do_compile(item):
        rec, _, lowered, _ = item
        t0 = time.time()
        try:
            c = lowered.compile()
        except Exception as e:  # pylint: disable=broad-except
            rec['error'] = f'compile: {type(e).__name__}: {e}'[:500]
            return None
        rec['t_compile'] = time.time() - t0
        return c

    # initial states: one reset per (task, backend) at the largest batch, sliced per program
    # (the opt variants share the default-physics reset; the state pytree is the same)
    resets = {}
    for rec, env, _, _ in items:
        k = (rec['task'], rec['backend'])
        bmax = max(r['batch'] for r, *_ in items if (r['task'], r['backend']) == k)
        if k not in resets:
            keys = jax.random.split(jax.random.PRNGKey(0), bmax)
            resets[k] = (jax.jit(jax.vmap(env.reset)).lower(keys), keys)

    with cf.ThreadPoolExecutor(max(1, min(len(items) + len(resets), spec.get('threads', 8)))) as ex:
        rfuts = {k: ex.submit(lambda lo: lo.compile(), v[0]) for k, v in resets.items()}
        futs = [ex.submit(do_compile, it) for it in items]
        mfuts = {k: ex.submit(lambda lo: lo.compile(), v[0]) for k, v in micro.items()}
        compiled = [f.result() for f in futs]
        states = {}
        for k, f in rfuts.items():
            try:
                states[k] = f.result()(resets[k][1])
            except Exception as e:  # pylint: disable=broad-except
                res['errors'].append(f'reset {k}: {type(e).__name__}: {e}'[:300])
        mcompiled = {}
        for k, f in mfuts.items():
            try:
                mcompiled[k] = f.result()
            except Exception as e:  # pylint: disable=broad-except
                res['errors'].append(f'micro {k}: {e}'[:300])
    for (rec, _, _, _), c in zip(items, compiled):
        if c is not None and (rec['task'], rec['backend']) not in states:
            rec['error'] = 'reset failed'
    jax.block_until_ready(list(states.values()))
    res['t_ready'] = time.time() - t_start
    log(name, f'compiled; ready after {res["t_ready"]:.1f}s')

    # HLO analysis of dumped programs
    dump = spec.get('dump_dir')
    if dump:
        for rec in res['programs']:
            f = find_dump(dump, rec['name'])
            if f:
                try:
                    rec['hlo'] = analyse_hlo(open(f).read(), T,
                                             rec.get('env', {}).get('iterations', 1))
                    rec['hlo_file'] = os.path.basename(f)
                except Exception as e:  # pylint: disable=broad-except
                    rec['hlo_error'] = str(e)[:300]
    save()
    open(os.path.join(ctrl, f'ready_{name}'), 'w').close()

    # barrier: wait for GO
    go = os.path.join(ctrl, f'go_{name}')
    while not os.path.exists(go):
        time.sleep(0.05)
    go_info = json.load(open(go))
    stop_at = go_info['stop_at']
    res['go_info'] = go_info
    sync_start = go_info.get('start_at')
    if sync_start:  # multi-process: start together
        while time.time() < sync_start:
            time.sleep(0.001)
    res['t_go'] = time.time()

    rng = np.random.default_rng(1)
    for (rec, env, _, _), c in zip(items, compiled):
        if c is None or 'error' in rec:
            continue
        if time.time() > stop_at:
            rec['skipped'] = 'deadline'
            continue
        B = rec['batch']
        vm = rec.get('vmap', True)
        st = jax.tree.map(lambda x: x[:B] if vm else x[0], states[(rec['task'], rec['backend'])])
        shape = (T, B, env.action_size) if vm else (T, env.action_size)
        acts = jp.asarray(rng.uniform(-1, 1, shape).astype(np.float32))
        try:
            tw0 = time.time()
            warm, ts, out = time_fn(c, (st, acts), spec.get('budget_s', 5.0),
                                    max_reps=spec.get('max_reps', 5),
                                    min_reps=spec.get('min_reps', 2))
            rec['wall_window'] = [tw0, time.time()]
            med = float(np.median(ts))
            rec.update(warm_s=warm, times_s=ts, median_s=med,
                       ms_per_env_step=med / T * 1e3,
                       env_steps_per_s=B * T / med,
                       us_per_env_step_per_env=med / T / B * 1e6,
                       spread=(max(ts) - min(ts)) / med if len(ts) > 1 else None)
            q = np.asarray(out.pipeline_state.q)
            rec['nonfinite_q'] = int((~np.isfinite(q)).sum())
            log(name, f"{rec['name']}: {rec['ms_per_env_step']:.3f} ms/env-step "
                      f"(warm {warm:.2f}s, reps {len(ts)})")
        except Exception as e:  # pylint: disable=broad-except
            rec['error'] = f'run: {type(e).__name__}: {e}'[:500]
        save()

    for k, c in mcompiled.items():
        if time.time() > stop_at:
            break
        try:
            _, args, n = micro[k]
            warm, ts, _ = time_fn(c, args, 2.0)
            res['micro'][k] = {'us_per_iter': float(np.median(ts)) / n * 1e6, 'times_s': ts}
        except Exception as e:  # pylint: disable=broad-except
            res['errors'].append(f'micro run {k}: {e}'[:300])
    res['t_done'] = time.time()
    save()
    open(os.path.join(ctrl, f'done_{name}'), 'w').close()
    log(name, 'done')


# ----------------------------------------------------------------------------------------------
# Driver
# ----------------------------------------------------------------------------------------------
def check_flags(cands, env_base, quick):
    """Returns (accepted flag string or None, log of attempts). Each try in a subprocess."""
    tries = []
    code = ('import jax, jax.numpy as jp\n'
            'f = jax.jit(lambda x: jax.lax.while_loop(lambda c: c[0] < 3, '
            'lambda c: (c[0] + 1, c[1] * 2.0), (0, x))[1])\n'
            'print(float(f(jp.float32(1.0))), jax.devices()[0].platform)\n')
    for flags in cands:
        env = dict(env_base, XLA_FLAGS=flags)
        try:
            r = subprocess.run([sys.executable, '-c', code], env=env, capture_output=True,
                               text=True, timeout=180)
            ok = r.returncode == 0 and r.stdout.strip().startswith('8.0')
            tries.append({'flags': flags, 'rc': r.returncode,
                          'tail': (r.stdout + r.stderr)[-400:]})
        except subprocess.TimeoutExpired:
            ok = False
            tries.append({'flags': flags, 'rc': 'timeout'})
        if ok:
            return flags, tries
    return None, tries


def versions():
    code = ('import jax, jaxlib, brax, mujoco, json\n'
            'from importlib.metadata import version as v\n'
            'd = dict(jax=jax.__version__, jaxlib=jaxlib.__version__, brax=v("brax"), '
            'mujoco=mujoco.__version__, mujoco_mjx=v("mujoco-mjx"), '
            'device=str(jax.devices()[0].device_kind), platform=jax.devices()[0].platform)\n'
            'print("VERS", json.dumps(d))\n')
    r = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True, timeout=180)
    for line in r.stdout.splitlines():
        if line.startswith('VERS'):
            return json.loads(line[5:])
    return {'error': r.stderr[-500:]}


def start_worker(spec, ctrl, env_base, flags, log_dir):
    path = os.path.join(ctrl, f'spec_{spec["name"]}.json')
    spec = dict(spec, ctrl=ctrl)
    json.dump(spec, open(path, 'w'))
    env = dict(env_base)
    env['XLA_FLAGS'] = ' '.join(x for x in [flags, spec.get('dump_flags', '')] if x)
    lf = open(os.path.join(log_dir, f'worker_{spec["name"]}.log'), 'w')
    p = subprocess.Popen([sys.executable, HERE, '--worker', path], env=env, stdout=lf,
                         stderr=subprocess.STDOUT)
    return p, lf


def driver_main(args):
    t0 = time.time()
    deadline = t0 + args.deadline
    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    work = args.work or os.path.join('/tmp', f'env_latency_{os.getpid()}')
    ctrl, dump_root, logs = (os.path.join(work, x) for x in ('ctrl', 'hlo', 'logs'))
    for d in (ctrl, dump_root, logs):
        os.makedirs(d, exist_ok=True)
    plan = make_plan(args.quick, args.plan)

    T = args.T or plan['T']
    cache = os.path.join(work, 'jax_cache')
    env_base = dict(os.environ)
    env_base.update(XLA_PYTHON_CLIENT_PREALLOCATE='false', XLA_PYTHON_CLIENT_MEM_FRACTION='0.12',
                    TF_CPP_MIN_LOG_LEVEL='2', PYTHONUNBUFFERED='1',
                    JAX_COMPILATION_CACHE_DIR=cache,
                    JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS='0',
                    JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES='0')
    env_base.pop('XLA_FLAGS', None)
    report = {'date': datetime.date.today().isoformat(), 'quick': args.quick, 'T': T,
              'argv': sys.argv, 'host_cpus': os.cpu_count(),
              'plan': 'quick' if args.quick else args.plan}
    try:
        report['nvidia_smi'] = subprocess.run(
            ['nvidia-smi', '--query-gpu=name,driver_version,memory.total,clocks.sm,clocks.max.sm',
             '--format=csv,noheader'], capture_output=True, text=True, timeout=30).stdout.strip()
    except Exception:  # pylint: disable=broad-except
        report['nvidia_smi'] = None

    def write_report():
        report['t_total_s'] = time.time() - t0
        json.dump(report, open(os.path.join(out, 'env_latency.json'), 'w'), indent=1)
        open(os.path.join(out, 'env_latency.md'), 'w').write(render_md(report))

    # 1. versions + flag acceptance (in parallel subprocesses)
    needed = sorted({g['flags'] for g in plan['groups']} |
                    {m['flags'] for m in plan['multiproc']})
    with cf.ThreadPoolExecutor(len(needed) + 1) as ex:
        fv = ex.submit(versions)
        ff = {k: ex.submit(check_flags, FLAG_SETS[k], env_base, args.quick) for k in needed}
        report['versions'] = fv.result()
        accepted, report['flag_checks'] = {}, {}
        for k, f in ff.items():
            acc, tries = f.result()
            report['flag_checks'][k] = {'accepted': acc, 'tries': tries}
            if acc is not None:
                accepted[k] = acc
    log('versions', report['versions'])
    log('flags accepted:', accepted)
    write_report()

    # 2. start all workers (compile concurrently)
    groups = [g for g in plan['groups'] if g['flags'] in accepted]
    procs = {}
    for g in groups:
        dump_dir = os.path.join(dump_root, g['name'])
        spec = dict(g, T=T, budget_s=args.budget_s,
                    dump_dir=dump_dir,
                    dump_flags=(f'--xla_dump_to={dump_dir} --xla_dump_hlo_as_text '
                                f'--xla_dump_hlo_module_re=.*_B1_T.*'))
        procs[g['name']] = start_worker(spec, ctrl, env_base, accepted[g['flags']], logs)
    log('started workers', list(procs))

    def ready(n):
        return os.path.exists(os.path.join(ctrl, f'ready_{n}'))

    def alive(n):
        return procs[n][0].poll() is None

    compile_deadline = t0 + args.compile_deadline
    while time.time() < compile_deadline and any(alive(n) and not ready(n) for n in procs):
        time.sleep(0.2)
    report['barrier'] = {n: ready(n) for n in procs}
    report['t_barrier_s'] = time.time() - t0
    log('barrier', report['barrier'], f'{report["t_barrier_s"]:.0f}s')

    # 3. timing, one worker at a time, in priority order
    mp_reserve = args.mp_reserve
    for n in procs:
        while alive(n) and not ready(n) and time.time() < deadline - mp_reserve:
            time.sleep(0.2)
        if not (alive(n) and ready(n)):
            log('worker', n, 'not ready / dead; skip')
            continue
        others = [m for m in procs if m != n and alive(m) and not ready(m)]
        stop_at = deadline - mp_reserve
        json.dump({'stop_at': stop_at, 'others_still_compiling': others},
                  open(os.path.join(ctrl, f'go_{n}'), 'w'))
        while alive(n) and not os.path.exists(os.path.join(ctrl, f'done_{n}')):
            time.sleep(0.1)
        # worker exits by itself after done
    for n, (p, lf) in procs.items():
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            p.kill()
        lf.close()
    report['groups'] = {}
    for n in procs:
        f = os.path.join(ctrl, f'res_{n}.json')
        report['groups'][n] = json.load(open(f)) if os.path.exists(f) else {'error': 'no result'}
    write_report()

    # 4. several processes sharing the GPU
    report['multiproc'] = []
    for mp in plan['multiproc']:
        if mp['flags'] not in accepted:
            continue
        if time.time() > deadline - 25:
            log('multiproc skipped (deadline)', mp)
            report['multiproc'].append(dict(mp, skipped='deadline'))
            continue
        report['multiproc'].append(run_multiproc(mp, accepted[mp['flags']], T, ctrl, env_base,
                                                 logs, deadline, args))
        write_report()

    # 5. pack HLO dumps (optimized HLO of batch-1 programs) + logs
    try:
        tar_path = os.path.join(out, 'env_latency_hlo_logs.tar.gz')
        with tarfile.open(tar_path, 'w:gz') as tf:
            for f in glob.glob(os.path.join(dump_root, '*', '*after_optimizations.txt')):
                tf.add(f, arcname=os.path.relpath(f, work))
            for f in glob.glob(os.path.join(logs, '*.log')):
                tf.add(f, arcname=os.path.relpath(f, work))
        if os.path.getsize(tar_path) > 15 * 2 ** 20:  # keep under the 16 MiB fetch limit
            with tarfile.open(tar_path, 'w:gz') as tf:
                for f in glob.glob(os.path.join(logs, '*.log')):
                    tf.add(f, arcname=os.path.relpath(f, work))
    except Exception as e:  # pylint: disable=broad-except
        report['tar_error'] = str(e)
    write_report()
    print(render_md(report))
    if not args.keep_work:
        shutil.rmtree(work, ignore_errors=True)


def run_multiproc(mp, flags, T, ctrl, env_base, logs, deadline, args):
    n = mp['nproc']
    tag = f"mp_{mp['flags']}_B{mp['program']['batch']}"
    env = dict(env_base, XLA_PYTHON_CLIENT_MEM_FRACTION=str(round(0.8 / n, 3)))
    procs = []
    for i in range(n):
        spec = dict(name=f'{tag}_{i}', programs=[mp['program']], micro=False, T=T,
                    budget_s=args.budget_s, min_reps=3, max_reps=3, threads=1)
        procs.append(start_worker(spec, ctrl, env, flags, logs))
    names = [f'{tag}_{i}' for i in range(n)]
    t_wait = time.time()
    while (time.time() < deadline - 15 and
           any(procs[i][0].poll() is None and not os.path.exists(
               os.path.join(ctrl, f'ready_{names[i]}')) for i in range(n))):
        time.sleep(0.1)
    rdy = [os.path.exists(os.path.join(ctrl, f'ready_{x}')) for x in names]
    start_at = time.time() + 0.5
    for x, r in zip(names, rdy):
        if r:
            json.dump({'stop_at': deadline - 5, 'start_at': start_at},
                      open(os.path.join(ctrl, f'go_{x}'), 'w'))
    for p, lf in procs:
        try:
            p.wait(timeout=max(1, deadline - time.time()))
        except subprocess.TimeoutExpired:
            p.kill()
        lf.close()
    per = []
    for x in names:
        f = os.path.join(ctrl, f'res_{x}.json')
        per.append(json.load(open(f)) if os.path.exists(f) else {'error': 'no result'})
    recs = [r['programs'][0] for r in per if r.get('programs') and 'median_s' in r['programs'][0]]
    B = mp['program']['batch']
    res = dict(mp, tag=tag, flags_used=flags, ready=rdy, t_startup_s=time.time() - t_wait,
               per_process=[{k: r.get(k) for k in ('median_s', 'ms_per_env_step', 'times_s',
                                                    'warm_s', 'wall_window', 'error')}
                            for r in (p.get('programs', [{}])[0] for p in per)])
    if recs:
        res['sum_env_steps_per_s'] = sum(r['env_steps_per_s'] for r in recs)
        # window-based: all timed calls of all processes, from the first start to the last end
        lo = min(r['wall_window'][0] for r in recs)
        hi = max(r['wall_window'][1] for r in recs)
        total = sum(B * T * (1 + len(r['times_s'])) for r in recs)
        res['window_env_steps_per_s'] = total / (hi - lo)
        res['n_ok'] = len(recs)
        res['median_ms_per_env_step_per_process'] = sorted(
            r['ms_per_env_step'] for r in recs)[len(recs) // 2]
    log('multiproc', tag, {k: res.get(k) for k in ('n_ok', 'sum_env_steps_per_s',
                                                   'window_env_steps_per_s')})
    return res


# ----------------------------------------------------------------------------------------------
# Report
# ----------------------------------------------------------------------------------------------
def render_md(rep):
    L = []
    v = rep.get('versions', {})
    L.append(f"# env latency ({rep.get('date')}, quick={rep.get('quick')})\n")
    L.append(f"device: {v.get('device')} ({v.get('platform')}); nvidia-smi: "
             f"{rep.get('nvidia_smi')}; jax {v.get('jax')} / jaxlib {v.get('jaxlib')}, brax "
             f"{v.get('brax')}, mujoco {v.get('mujoco')}, mujoco-mjx {v.get('mujoco_mjx')}; "
             f"scan length T={rep.get('T')} env steps; host CPUs {rep.get('host_cpus')}\n")
    fc = rep.get('flag_checks', {})
    if fc:
        L.append('## XLA flag sets\n')
        L.append('| name | accepted flags |')
        L.append('|---|---|')
        for k, d in fc.items():
            L.append(f"| {k} | `{d['accepted']}` |" if d['accepted'] is not None else
                     f"| {k} | REJECTED (tried {[t['flags'] for t in d['tries']]}) |")
        L.append('')
    groups = rep.get('groups', {})
    if groups:
        cols = list(groups)
        rows = {}
        for g, gr in groups.items():
            for p in gr.get('programs', []):
                key = (p['task'], p['backend'], p['opt'],
                       p['batch'] if p.get('vmap', True) else '1 (no vmap)')
                rows.setdefault(key, {})[g] = p
        order = sorted(rows, key=lambda k: (k[0], k[1] != 'mjx', k[1], k[2] != 'default',
                                            k[2], -(k[3] if isinstance(k[3], int) else 0)))

        def table(title, cell):
            L.append(title)
            L.append('| task | backend | physics | batch | ' + ' | '.join(cols) + ' |')
            L.append('|---|---|---|---|' + '---|' * len(cols))
            for key in order:
                cells = [cell(rows[key].get(g)) for g in cols]
                L.append(f'| {key[0]} | {key[1]} | {key[2]} | {key[3]} | ' + ' | '.join(cells) + ' |')
            L.append('')

        def latency(p):
            if p is None:
                return ''
            if 'ms_per_env_step' in p:
                return f"{p['ms_per_env_step']:.3f}"
            return p.get('skipped') or ('err' if 'error' in p else 'n/a')

        table('## ms per env step (whole batch; median of repeats)\n', latency)
        table('## env steps per second (batch x T / median time)\n',
              lambda p: f"{p['env_steps_per_s']:,.0f}" if p and 'env_steps_per_s' in p else '')
        L.append('## compile time (s) and HLO of batch-1 programs\n')
        L.append('| group | program | t_compile | fusions (static) | whiles (static) | '
                 'kernels/env step (solver while at max iters) | same at 1 iter | '
                 'host syncs/env step (max) | cmdbuf launches/env step | '
                 'custom calls/env step | spread |')
        L.append('|---|---|---|---|---|---|---|---|---|---|---|')
        for g, gr in groups.items():
            for p in gr.get('programs', []):
                h = p.get('hlo')
                tc = p.get('t_compile')
                sp = p.get('spread')
                if h:
                    e = h['per_env_step']
                    e1 = h.get('per_env_step_dyn1', e)
                    L.append(f"| {g} | {p['name']} | {tc:.1f} | {h['static']['fusions']} | "
                             f"{h['static']['whiles']} | {e['kernels']:.0f} | "
                             f"{e1['kernels']:.0f} | {e['syncs']:.0f} |"
                             f" {e['cmdbuf_launches']:.0f} | {e['custom_calls']:.0f} | "
                             f"{sp if sp is None else round(sp, 3)} |")
                else:
                    L.append(f"| {g} | {p['name']} | {tc if tc is None else round(tc, 1)} |"
                             f" | | | | | | | {sp if sp is None else round(sp, 3)} |")
        L.append('')
        proj = [k for k in rows if k[3] == 1050]
        if proj:
            L.append('## projection: hours per stage of 2e6 sequential env steps, all runs '
                     'vmapped at batch 1050 (= 2e6 x ms per env step)\n')
            L.append('| task | backend | physics | ' + ' | '.join(cols) + ' |')
            L.append('|---|---|---|' + '---|' * len(cols))
            for key in sorted(proj):
                cells = []
                for g in cols:
                    p = rows[key].get(g)
                    cells.append(f"{2e6 * p['ms_per_env_step'] / 3.6e6:.2f}"
                                 if p and 'ms_per_env_step' in p else '')
                L.append(f'| {key[0]} | {key[1]} | {key[2]} | ' + ' | '.join(cells) + ' |')
            L.append('')
        mic = {g: gr.get('micro', {}) for g, gr in groups.items() if gr.get('micro')}
        if mic:
            L.append('## loop micro-benchmarks (us per iteration, tiny body)\n')
            L.append('| group | ' + ' | '.join(sorted({k for d in mic.values() for k in d})) + ' |')
            ks = sorted({k for d in mic.values() for k in d})
            L.append('|---|' + '---|' * len(ks))
            for g, d in mic.items():
                L.append(f'| {g} | ' + ' | '.join(f"{d[k]['us_per_iter']:.2f}" if k in d else ''
                                                  for k in ks) + ' |')
            L.append('')
        errs = [(g, p['name'], p['error']) for g, gr in groups.items()
                for p in gr.get('programs', []) if 'error' in p]
        if errs:
            L.append('## errors\n')
            for e in errs:
                L.append(f'- {e[0]} {e[1]}: `{e[2][:200]}`')
            L.append('')
    mps = rep.get('multiproc', [])
    if mps:
        L.append('## several processes sharing one GPU\n')
        L.append('| flags | program | processes ok | ms/env step per process (median) | '
                 'sum env-steps/s | window env-steps/s | single process env-steps/s |')
        L.append('|---|---|---|---|---|---|---|')
        for m in mps:
            pr = m['program']
            single = ''
            g = groups.get(m['flags'], {})
            for p in g.get('programs', []):
                if (p['task'], p['backend'], p['opt'], p['batch']) == (
                        pr['task'], pr['backend'], pr['opt'], pr['batch']) and \
                        'env_steps_per_s' in p:
                    single = f"{p['env_steps_per_s']:,.0f}"
            if 'skipped' in m:
                L.append(f"| {m['flags']} | {prog_name(pr, rep.get('T'))} | skipped | | | | |")
                continue
            L.append(f"| {m['flags']} | {prog_name(pr, rep.get('T'))} | {m.get('n_ok', 0)}/"
                     f"{m['nproc']} | {m.get('median_ms_per_env_step_per_process', float('nan')):.3f}"
                     f" | {m.get('sum_env_steps_per_s', 0):,.0f} | "
                     f"{m.get('window_env_steps_per_s', 0):,.0f} | {single} |")
        L.append('')
    L.append(f"total wall {rep.get('t_total_s', 0):.0f}s; barrier at "
             f"{rep.get('t_barrier_s', 0):.0f}s: {rep.get('barrier')}\n")
    return '\n'.join(L)


# ----------------------------------------------------------------------------------------------
# Fidelity: 1000-step divergence vs the default physics, same initial states and actions
# ----------------------------------------------------------------------------------------------
FIDELITY_VARIANTS = {
    'halfcheetah': [('mjx', 'it1_ls4'), ('mjx', 'it1_ls4_noeulerdamp'), ('mjx', 'it4_ls4'),
                    ('mjx', 'it1_ls8'), ('mjx', 'it2_ls8'),
                    ('generalized', 'default'), ('positional', 'default'), ('spring', 'default')],
    'hopper': [('mjx', 'it1_ls4'), ('mjx', 'it4_ls4')],
    'walker2d': [('mjx', 'it4_ls4'), ('mjx', 'it1_ls4')],
    'ant': [('mjx', 'it1_ls1'), ('generalized', 'default'), ('positional', 'default'),
            ('spring', 'default')],
    'humanoid': [('mjx', 'it1_ls1'), ('generalized', 'default'), ('positional', 'default'),
                 ('spring', 'default')],
}


def fidelity_main(args):
    import numpy as np
    import jax
    steps, B = args.fid_steps, args.fid_batch
    tasks = args.fid_tasks.split(',') if args.fid_tasks else list(FIDELITY_VARIANTS)
    custom = ([tuple(v.split(':')) for v in args.fid_variants.split(',')]
              if args.fid_variants else None)
    out = os.path.abspath(args.out)
    os.makedirs(out, exist_ok=True)
    path = os.path.join(out, 'fidelity.json')
    res = json.load(open(path)) if os.path.exists(path) else {}
    res['_meta'] = {'steps': steps, 'batch': B, 'device': str(jax.devices()[0].device_kind),
                    'jax': jax.__version__, 'date': datetime.date.today().isoformat(),
                    'x64': bool(jax.config.jax_enable_x64)}

    def run_from(env, st, acts):
        def body(s, a):
            s = jax.vmap(env.step)(s, a)
            return s, (s.pipeline_state.q, s.reward)
        _, (qs, rs) = jax.lax.scan(body, st, acts)
        return qs, rs

    def rollout(env, keys, acts):
        return run_from(env, jax.vmap(env.reset)(keys), acts)

    def rollout_perturbed(env, keys, acts, eps):
        st = jax.vmap(env.reset)(keys)
        ps = st.pipeline_state
        q = ps.q.at[:, 0].add(eps)  # nudge the root coordinate by eps
        ps2 = jax.vmap(lambda q, qd: env.pipeline_init(q, qd))(q, ps.qd)
        return run_from(env, st.replace(pipeline_state=ps2), acts)

    def compare(qa, ra, qb, rb):
        d = np.asarray(qb, np.float64) - np.asarray(qa, np.float64)  # [steps, B, nq]
        rms_t = np.sqrt((d ** 2).mean(axis=2))  # [steps, B]
        Ra, Rb = np.asarray(ra, np.float64).sum(0), np.asarray(rb, np.float64).sum(0)
        rel = np.abs(Rb - Ra) / np.maximum(np.abs(Ra), 1e-9)
        first_1e2 = [int(np.argmax(rms_t[:, i] > 1e-2)) if (rms_t[:, i] > 1e-2).any() else None
                     for i in range(rms_t.shape[1])]
        return {'qpos_max_abs': float(np.abs(d).max()),
                'qpos_final_rms_mean': float(rms_t[-1].mean()),
                'qpos_rms_at_step': {str(s): float(rms_t[s - 1].mean())
                                     for s in (10, 100, 1000) if s <= rms_t.shape[0]},
                'first_step_rms_gt_1e-2': first_1e2,
                'return_ref_mean': float(Ra.mean()), 'return_var_mean': float(Rb.mean()),
                'return_rel_diff_mean': float(rel.mean()),
                'return_rel_diff_max': float(rel.max()),
                'rel_diff_of_mean_return': float(abs(Rb.mean() - Ra.mean()) /
                                                 max(abs(Ra.mean()), 1e-9))}

    for task in tasks:
        t0 = time.time()
        ref_env = make_env(task)
        keys = jax.random.split(jax.random.PRNGKey(42), B)
        acts = jax.random.uniform(jax.random.PRNGKey(7), (steps, B, ref_env.action_size),
                                  minval=-1, maxval=1)
        qa, ra = jax.jit(lambda k, a: rollout(ref_env, k, a))(keys, acts)
        tr = res.setdefault(task, {})
        tr['_ref'] = {'env': env_info(ref_env), 'return_mean': float(np.asarray(ra).sum(0).mean()),
                      'nonfinite': int((~np.isfinite(np.asarray(qa))).sum())}
        # chaos floor: same physics, root coordinate nudged by 1e-6 at reset
        qb, rb = jax.jit(lambda k, a: rollout_perturbed(ref_env, k, a, 1e-6))(keys, acts)
        tr['default_perturbed_1e-6'] = compare(qa, ra, qb, rb)
        log(task, 'floor', tr['default_perturbed_1e-6'])
        for backend, opt in (custom or FIDELITY_VARIANTS[task]):
            k = f'{backend}:{opt}'
            try:
                env = make_env(task, backend, opt)
                qb, rb = jax.jit(lambda k_, a: rollout(env, k_, a))(keys, acts)
                tr[k] = compare(qa, ra, qb, rb)
                tr[k]['env'] = env_info(env)
                tr[k]['nonfinite'] = int((~np.isfinite(np.asarray(qb))).sum())
                log(task, k, {x: tr[k][x] for x in ('qpos_max_abs', 'qpos_final_rms_mean',
                                                   'return_rel_diff_mean')})
            except Exception as e:  # pylint: disable=broad-except
                tr[k] = {'error': f'{type(e).__name__}: {e}'[:300]}
                log(task, k, 'ERROR', e)
            json.dump(res, open(path, 'w'), indent=1)
        log(task, f'done in {time.time() - t0:.0f}s')
    json.dump(res, open(path, 'w'), indent=1)
    open(os.path.join(out, 'fidelity.md'), 'w').write(render_fidelity_md(res))
    print(render_fidelity_md(res))


def render_fidelity_md(res):
    m = res.get('_meta', {})
    L = [f"# fidelity vs default physics ({m.get('steps')} env steps, {m.get('batch')} envs, "
         f"{m.get('device')}, jax {m.get('jax')}, {m.get('date')})\n",
         '| task | variant | qpos max abs diff | qpos RMS @10 | @100 | @1000 (final) | '
         'mean return ref | mean return var | mean rel. return diff (per env) | '
         'rel. diff of mean return |',
         '|---|---|---|---|---|---|---|---|---|---|']
    for task, tr in res.items():
        if task.startswith('_'):
            continue
        for k, d in tr.items():
            if k.startswith('_'):
                continue
            if 'error' in d:
                L.append(f'| {task} | {k} | error: {d["error"][:80]} |||||||')
                continue
            r = d['qpos_rms_at_step']
            L.append(f"| {task} | {k} | {d['qpos_max_abs']:.3g} | {r.get('10', float('nan')):.3g}"
                     f" | {r.get('100', float('nan')):.3g} | {d['qpos_final_rms_mean']:.3g} | "
                     f"{d['return_ref_mean']:.1f} | {d['return_var_mean']:.1f} | "
                     f"{d['return_rel_diff_mean']:.3f} | {d['rel_diff_of_mean_return']:.3f} |")
    return '\n'.join(L) + '\n'


def main():
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--out', default=os.environ.get('OUT', 'benchmarks/results/env_latency'))
    ap.add_argument('--quick', action='store_true', help='tiny sizes (CPU debugging)')
    ap.add_argument('--plan', default='gpu', choices=['gpu', 'gpu-core', 'gpu-next', 'cpu'],
                    help='gpu: the full lever matrix; cpu: batch 1/150, default flags only')
    ap.add_argument('--T', type=int, default=0, help='scan length in env steps')
    ap.add_argument('--deadline', type=float, default=480,
                    help='seconds after start by which all timing must end')
    ap.add_argument('--compile-deadline', type=float, default=240,
                    help='seconds after start to wait for all workers at the barrier')
    ap.add_argument('--mp-reserve', type=float, default=70,
                    help='seconds kept for the multi-process stage')
    ap.add_argument('--budget-s', type=float, default=4.0,
                    help='timed seconds per program (2..5 repeats after warm-up)')
    ap.add_argument('--work', default=None)
    ap.add_argument('--keep-work', action='store_true')
    ap.add_argument('--worker', default=None, help=argparse.SUPPRESS)
    ap.add_argument('--fidelity', action='store_true')
    ap.add_argument('--fid-steps', type=int, default=1000)
    ap.add_argument('--fid-batch', type=int, default=8)
    ap.add_argument('--fid-tasks', default='')
    ap.add_argument('--fid-variants', default='',
                    help='comma list backend:opt, e.g. mjx:it4_ls4,mjx:it1_ls4')
    args = ap.parse_args()
    if args.worker:
        worker_main(args.worker)
    elif args.fidelity:
        fidelity_main(args)
    else:
        driver_main(args)


if __name__ == '__main__':
    main()
