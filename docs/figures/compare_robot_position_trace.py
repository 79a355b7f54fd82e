import numpy as np, jax, jax.numpy as jnp
from jaxmpc import compare as C, rollout as ro
from jaxmpc.tuning import search as S
spec = C.load_spec("sweeps/compare_robot_position.toml")
for fam, group, params in (("mpc", {"reference": "preview", "disturbance": "prediction"}, {"hp": 13.0}),
                           ("pid", {"derivative": "error", "anti_windup": "clamp"},
                            {"kp": 61.45, "ki": 1122.0, "kd": 0.8845, "tau_f": 1.496e-4, "kb": 0.0})):
    batch, n_nom, rows = C.variants(spec, fam)
    cfg = C.base_cfg(spec, fam).replace(traces=True, checkpoint=False, **group)
    f = jax.jit(jax.vmap(lambda sc: ro.rollout(cfg, S._apply(cfg, sc, params, {}))))
    m = f(batch)
    tr = m.traces
    e = np.asarray(tr.y - tr.ref)  # (V, T, n)
    T = e.shape[1]
    for v in range(e.shape[0]):
        ab = np.max(np.abs(e[v]), axis=1)
        pts = {t: ab[int(t / cfg.Ts) - 1] for t in (1.0, 1.5, 2.0, 2.5, 3.0)}
        print(fam, v, {k: round(float(x), 5) for k, x in rows[v].items() if k != "variant"},
              "max|e| at", {t: f"{x:.4f}" for t, x in pts.items()},
              "rms", f"{float(np.sqrt(np.mean(e[v]**2))):.4f}", "settling", f"{float(m.settling_time[v]):.2f}", flush=True)
