"""``fara-gym evaluate``: controllers and trained agents on the same seeded episodes.

A controller runs on the bare env, an agent on the wrapper it was trained with; both go
through ``run_episode`` and the metrics of the reproduction, computed on every 1 kHz
physics step (an agent's wrapper reports its substeps).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from agents.scenarios import scenario_kwargs
from fara_gym.experiments.io import (atomic_write, file_digests, staged, write_json, write_text,
                                     writing)
from fara_gym.experiments.metrics import tracking_metrics
from fara_gym.protocols import PolicyPredictor

METRICS = ("rmse_transient", "rmse_steady", "chattering", "max_abs_error_steady")


def run_episode(env: Any, policy: PolicyPredictor, seed: int) -> dict:
    """One episode until truncation or termination; errors and torques at every physics step."""
    obs, _ = env.reset(seed=seed)
    errors, torques = [env.unwrapped.tracking_error[None]], []
    start = np.ones(1, dtype=bool)
    terminated = truncated = False
    info: dict = {}
    while not (terminated or truncated):
        action, _ = policy.predict(obs[None], episode_start=start, deterministic=True)
        start = np.zeros(1, dtype=bool)
        obs, _, terminated, truncated, info = env.step(action[0])
        sub = info.get("substeps")
        errors.append(sub["tracking_error"] if sub else info["tracking_error"][None])
        torques.append(sub["applied_torque"] if sub else info["applied_torque"][None])
    e, u = np.concatenate(errors), np.concatenate(torques)
    t = np.arange(len(e)) * env.unwrapped.dt
    out = tracking_metrics(t, e, u)
    out.update(terminated=bool(terminated), termination_reason=info.get("termination_reason", ""),
               simulated_s=float(t[-1]))
    return out


def agent_labels(agents: list[str], taken: list[str] = ()) -> list[str]:
    """A unique label per agent folder: the folder's name, or as many trailing path parts
    as it takes to tell folders apart (``seedA/agent``, ``seedB/agent``) and to differ
    from a controller's name. The same folder given twice is refused."""
    from fara_gym.validation import ValidationError

    resolved = [Path(a).resolve() for a in agents]
    for i, r in enumerate(resolved):
        if r in resolved[:i]:
            raise ValidationError(f"--agent {agents[i]!r} is given more than once "
                                  f"(as {agents[resolved.index(r)]!r} before)")
    labels = []
    for r in resolved:
        for k in range(1, len(r.parts) + 1):
            label = "/".join(r.parts[-k:])
            others = [o for o in resolved if o != r]
            if label not in taken and not any("/".join(o.parts[-k:]) == label for o in others):
                break
        labels.append(label)
    return labels


def build_candidates(controllers: list[str], agents: list[str]):
    import controllers as ctrl
    from fara_gym.validation import check_unique

    for name in controllers:
        if name not in ctrl.METHODS:
            raise ValueError(f"unknown controller {name!r}; choose from {', '.join(ctrl.METHODS)}")
    check_unique("--controllers", controllers)
    labels = agent_labels(agents, taken=list(controllers))
    loaded = []
    for path in agents:
        from agents.policy import AgentPolicy

        loaded.append(AgentPolicy(path))
    for name in controllers:
        yield name, (lambda env, n=name: (env, ctrl.METHODS[n].from_env(env)))
    for label, agent in zip(labels, loaded):
        yield label, (lambda env, a=agent: (a.wrap(env), a))


def parse_env_kwargs(items: list[str]) -> dict[str, Any]:
    """``["payload_mass=5", "reference=random"]`` → a dict (YAML values: numbers, booleans,
    lists such as ``[0.1, 0, 0]``); ``ValueError`` on a malformed item. Keys and values are
    validated by the env itself (``evaluate``)."""
    out: dict[str, Any] = {}
    if not items:  # the usual call: no YAML needed (a core install has none)
        return out
    import yaml

    for item in items:
        key, sep, text = str(item).partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--env-kwargs takes key=value, got {item!r}")
        try:
            out[key.strip()] = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ValueError(f"--env-kwargs {key}: cannot parse {text!r}: {exc}") from None
    return out


def _env_options(scenario: str, env_kwargs: dict[str, Any], duration_s: float,
                 initial_noise: float) -> dict[str, Any]:
    """The scenario's options, then ``env_kwargs``; unknown keys and the two options the
    command sets itself are refused, and one env is built to validate the values."""
    import inspect

    from fara_gym.env import FaraAT2Env

    valid = set(inspect.signature(FaraAT2Env.__init__).parameters) - {"self", "render_mode"}
    own = {"episode_length_s": "--duration", "initial_position_noise": "--initial-noise"}
    for key in env_kwargs:
        if key in own:
            raise ValueError(f"--env-kwargs {key}: set it with {own[key]}")
        if key not in valid:
            raise ValueError(f"--env-kwargs: unknown env option {key!r}; valid: {sorted(valid - set(own))}")
    options = {**scenario_kwargs(scenario), **env_kwargs, "episode_length_s": duration_s,
               "initial_position_noise": initial_noise}
    FaraAT2Env(**options).close()  # a bad value fails here, before any episode or file
    return options


OUTPUTS = ("evaluation.md", "evaluation.png", "evaluation.json")


def evaluate(scenario: str, controllers: list[str], agents: list[str], episodes: int, out: str | Path,
             duration_s: float = 30.0, seed: int = 0, initial_noise: float = 0.0,
             progress: bool = True, env_kwargs: dict[str, Any] | None = None,
             video: bool = False, video_fps: float = 25.0, plant: str | None = None) -> dict:
    """Every candidate on episodes seeded seed..seed+episodes−1; writes evaluation.json/.md/.png.

    ``env_kwargs``: ``FaraAT2-v0`` options on top of the scenario's. ``video``: each
    candidate's first episode is also written to ``out/videos/<candidate>.mp4`` in real
    time (``fara_gym.video.RealTimeVideo``; the 'video' extra). ``plant``: a name of
    ``fara_gym.plants.PLANTS`` (default: the env's default, or ``env_kwargs["plant"]``);
    recorded in evaluation.json.

    The folder is locked before any work (a second writer is refused at once) and its
    files are published together, evaluation.json last with the others' SHA-256
    (``fara_gym.experiments.io.staged``): a kill leaves the previous evaluation or this one.
    """
    env_kwargs = _check_arguments(controllers, agents, episodes, out, duration_s, seed,
                                  initial_noise, env_kwargs, plant)
    labels = list(controllers) + agent_labels(agents, taken=list(controllers))
    videos = [f"videos/{_file_label(label)}.mp4" for label in labels] if video else []
    with writing(out, "evaluation", OUTPUTS + tuple(videos), ("videos",) if video else ()) as out:
        kwargs = _env_options(scenario, env_kwargs, duration_s, initial_noise)
        if video:
            from fara_gym.video import check_video_support

            check_video_support()
        # Every candidate (and every agent folder's files) loaded before the first episode.
        candidates = list(build_candidates(controllers, agents))
        with staged(out, last="evaluation.json") as stage:
            results = _run_all(candidates, kwargs, episodes, seed, progress,
                               stage / "videos" if video else None, video_fps)
            results = {"scenario": scenario, "plant": _plant_name(kwargs), "episodes": episodes,
                       "duration_s": duration_s, "seed": seed, "initial_noise": initial_noise,
                       **({"env_kwargs": env_kwargs} if env_kwargs else {}), "candidates": results}
            _write_outputs(stage, out, results, videos)
    return results


def _check_arguments(controllers, agents, episodes, out, duration_s, seed, initial_noise,
                     env_kwargs, plant) -> dict[str, Any]:
    """``evaluate``'s checks that need no simulator; returns the env options given."""
    from fara_gym.env import MAX_TIME_S
    from fara_gym.plants import get_plant
    from fara_gym.validation import check_int, check_number, check_output_dir, check_seed

    env_kwargs = dict(env_kwargs or {})
    if plant is not None:
        if "plant" in env_kwargs and env_kwargs["plant"] != plant:
            raise ValueError(f"--plant {plant!r} and --env-kwargs plant={env_kwargs['plant']!r} disagree")
        env_kwargs["plant"] = get_plant(plant).name
    if not (isinstance(episodes, int) and episodes >= 1):
        raise ValueError(f"episodes must be an integer >= 1, got {episodes!r}")
    check_number("duration", duration_s, 0.0, MAX_TIME_S, low_open=True)
    check_seed("--seed", seed)
    check_int("--episodes", episodes, 1, 10_000)
    check_seed("--seed + --episodes - 1 (the last episode's seed)", seed + episodes - 1)
    check_number("--initial-noise", initial_noise, 0.0, np.pi)
    check_output_dir("--out", out)
    if not controllers and not agents:
        raise ValueError("nothing to evaluate: give --controllers and/or --agent")
    return env_kwargs


def _plant_name(kwargs: dict[str, Any]) -> str:
    from fara_gym.plants import DEFAULT_PLANT, get_plant

    return get_plant(kwargs.get("plant", DEFAULT_PLANT)).name


def _run_all(candidates: list, kwargs: dict[str, Any], episodes: int, seed: int, progress: bool,
             video_dir: Path | None, video_fps: float) -> dict[str, Any]:
    """{label: aggregate} of every candidate on episodes seed..seed+episodes−1; the first
    episode of each recorded into ``video_dir`` if given."""
    from fara_gym.env import FaraAT2Env

    bar = None
    if progress:
        try:
            from tqdm.auto import tqdm
            bar = tqdm(total=len(candidates) * episodes, desc="evaluate", unit="episode")
        except ImportError:
            pass
    out: dict[str, Any] = {}
    for label, build in candidates:
        per_episode = []
        for i in range(episodes):
            if video_dir is not None and i == 0:
                from fara_gym.video import RealTimeVideo

                base = RealTimeVideo(FaraAT2Env(**kwargs, render_mode="rgb_array"),
                                     video_dir / f"{_file_label(label)}.mp4", fps=video_fps)
            else:
                base = FaraAT2Env(**kwargs)
            env, policy = build(base)
            try:
                per_episode.append(run_episode(env, policy, seed + i))
            finally:
                env.close()
            if bar is not None:
                bar.update()
        out[label] = _aggregate(per_episode)
    if bar is not None:
        bar.close()
    return out


def _write_outputs(stage: Any, out: Path, results: dict, videos: list[str]) -> None:
    """evaluation.md, the figure, then evaluation.json naming the others' SHA-256, into
    the stage; an earlier run's figure or videos that this run did not make are removed."""
    write_text(stage / "evaluation.md", markdown(results))
    try:
        _plot(results, stage / "evaluation.png")
    except ImportError:
        pass
    made = ["evaluation.md", *(n for n in ("evaluation.png", *videos) if (stage / n).is_file())]
    old_videos = [f"videos/{p.name}" for p in (out / "videos").glob("*.mp4")] if (out / "videos").is_dir() else []
    stage.remove += [n for n in ("evaluation.png", *old_videos) if n not in made]
    results["files"] = file_digests(stage.path, made)
    write_json(stage / "evaluation.json", results)  # last: it describes the files above


def _file_label(label: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in label)


def _aggregate(per_episode: list[dict]) -> dict:
    agg = {}
    for key in METRICS:
        arr = np.array([ep[key] for ep in per_episode])  # (episodes, 3); NaN: window empty
        ok = np.isfinite(arr)
        n = ok.sum(axis=0)
        mean = np.where(n > 0, np.where(ok, arr, 0.0).sum(axis=0) / np.maximum(n, 1), np.nan)
        var = np.where(ok, (arr - mean) ** 2, 0.0).sum(axis=0) / np.maximum(n, 1)
        agg[key] = {"mean": mean.tolist(), "std": np.where(n > 0, np.sqrt(var), np.nan).tolist()}
    agg["terminated"] = sum(ep["terminated"] for ep in per_episode)
    agg["termination_reasons"] = sorted({ep["termination_reason"] for ep in per_episode if ep["terminated"]})
    agg["episodes"] = per_episode
    return agg


def markdown(results: dict) -> str:
    lines = [f"# Evaluation on scenario `{results['scenario']}` ({results['episodes']} episode(s) "
             f"of {results['duration_s']:g} s, seeds {results['seed']}..{results['seed'] + results['episodes'] - 1})",
             "", "Mean ± std over episodes, per joint (J1, J2, J3).", "",
             "| candidate | RMSE 0–1.5 s [rad] | RMSE 1.5 s–end [rad] | chattering Σ\\|Δτ\\| [N·m] | max \\|e\\| after 1.5 s [rad] | diverged |",
             "|---|---|---|---|---|---|"]
    empty = False
    for label, c in results["candidates"].items():
        cells = []
        for k in METRICS:
            parts = []
            for m, s in zip(c[k]["mean"], c[k]["std"]):
                if np.isfinite(m):
                    parts.append(f"{m:.3g}±{s:.2g}")
                else:  # no sample in the window (an episode shorter than 1.5 s, or diverged)
                    parts.append("–")
                    empty = True
            cells.append(", ".join(parts))
        div = f"{c['terminated']} ({'; '.join(c['termination_reasons'])})" if c["terminated"] else "0"
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {div} |")
    if empty:
        lines += ["", "– : no sample in that window (the steady-state window starts at 1.5 s: "
                  "use --duration > 1.5, or the episode ended before it)."]
    return "\n".join(lines) + "\n"


def _plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(results["candidates"])
    fig, ax = plt.subplots(1, 2, figsize=(13, 4.2))
    width = 0.8 / max(len(labels), 1)
    colors = plt.cm.tab20(np.linspace(0, 1, 20))
    for k, (key, title) in enumerate((("rmse_transient", "RMSE 0–1.5 s"), ("rmse_steady", "RMSE 1.5 s–end"))):
        for i, label in enumerate(labels):
            c = results["candidates"][label][key]
            ax[k].bar(np.arange(3) + i * width, c["mean"], width, yerr=c["std"], label=label,
                      color=colors[i % 20])
        ax[k].set_yscale("log")
        ax[k].set_xticks(np.arange(3) + width * (len(labels) - 1) / 2, ["joint 1", "joint 2", "joint 3"])
        ax[k].set_ylabel("RMSE of e1 [rad]")
        ax[k].set_title(f"{title} ({results['scenario']})")
    ax[1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), ncol=1 + len(labels) // 16)
    fig.tight_layout()
    atomic_write(path, lambda f: fig.savefig(f, format="png", dpi=110), binary=True)
    plt.close(fig)
