"""Entry point: compose the config, build env -> collector -> buffer -> dataset -> agent, fit.

    python -m simsr.train experiment=finger_spin seed=3 agent.batch_size=256
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from simsr.cli import cli
from simsr.config import validate
from simsr.errors import SimSRError, one_line

CONFIG_DIR = str(Path(__file__).resolve().parents[2] / "conf")

# The agent draws its batch inside training_step (see SimSRAgent.training_step) on purpose.
warnings.filterwarnings("ignore", message=".*dataloader_iter.*")
warnings.filterwarnings("ignore", message=".*isinstance\\(treespec, LeafSpec\\).*")


def build_env(env_cfg: DictConfig, seed: int):
    from simsr.envs import make_env

    return make_env(seed=seed, **OmegaConf.to_container(env_cfg, resolve=True))


def train(cfg: DictConfig, run_dir: Path):
    """Build env -> collector -> buffer -> dataset -> agent and fit; continue from the run
    directory's newest checkpoint (or `resume=PATH`) if there is one. Returns the Trainer."""
    # Imported here, not at the top: a mistyped command line is refused in a second,
    # without loading torch and Lightning first.
    import lightning as L
    import torch
    from lightning.pytorch.loggers import TensorBoardLogger
    from torch.utils.data import DataLoader

    from simsr import checkpoint
    from simsr.agent import SimSRAgent
    from simsr.callbacks import Collector, Evaluator, FrameProgressBar
    from simsr.callbacks.checkpointer import Checkpointer, restore
    from simsr.callbacks.guard import FiniteGuard
    from simsr.data import ReplayBuffer, ReplayDataset

    t = cfg.trainer
    resume_path = checkpoint.find_resume_checkpoint(cfg.resume, run_dir)
    payload = checkpoint.read(resume_path) if resume_path else None
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    if t.num_threads:
        torch.set_num_threads(t.num_threads)

    train_env = build_env(cfg.env, cfg.seed)
    eval_env = build_env(cfg.env, cfg.seed + t.eval_seed_offset)
    if payload:
        checkpoint.check_compatible(payload, resume_path, OmegaConf.to_container(cfg, resolve=True),
                                    train_env.obs_shape, train_env.action_dim)
    buffer = ReplayBuffer(
        capacity=t.replay_capacity,
        frame_shape=train_env.frame_shape,
        frame_dtype=train_env.obs_dtype,
        frame_stack=train_env.frame_stack,
        action_dim=train_env.action_dim,
        seed=cfg.seed,
    )
    # Its own generator: creating the loader's iterator must not draw from the global RNG,
    # or a resumed run would not continue the uninterrupted one's random stream.
    loader = DataLoader(ReplayDataset(buffer, cfg.agent.batch_size), batch_size=None,
                        num_workers=0, generator=torch.Generator())
    agent = SimSRAgent(train_env.obs_shape, train_env.action_dim, cfg.agent)

    collector = Collector(train_env, buffer, t.total_frames, t.seed_steps, t.log_every_updates, cfg.seed)
    evaluator = Evaluator(eval_env, collector, t.eval_every_frames, t.eval_episodes, run_dir,
                          at_start=t.eval_at_start, video=t.eval_video)
    if payload:
        restore(payload, resume_path, agent, collector, evaluator, buffer)
        print(f"simsr: resuming from {resume_path} at frame {collector.frames}", flush=True)
        if collector.done:
            print(f"simsr: the run is complete ({collector.frames} >= trainer.total_frames="
                  f"{t.total_frames}); raise trainer.total_frames to train further", flush=True)
            return None
    checkpointer = Checkpointer(run_dir, cfg, collector, evaluator, buffer, train_env.obs_shape,
                                train_env.action_dim, t.checkpoint_every_frames,
                                t.keep_checkpoints, resume_payload=payload)
    # The evaluator first: frame 0 is evaluated before the seed steps. The checkpointer after
    # the parts whose state it saves.
    callbacks = [evaluator, collector, FiniteGuard(collector, t.log_every_updates), checkpointer]
    if t.progress_bar:
        callbacks.append(FrameProgressBar(collector, evaluator))

    # On resume, events the interrupted run logged after its checkpoint are hidden.
    purge = {"purge_step": collector.frames + 1} if payload else {}
    trainer = L.Trainer(
        accelerator=t.accelerator,
        devices=t.devices,
        max_epochs=1,  # one endless epoch over the streaming dataset; the collector stops it
        logger=TensorBoardLogger(save_dir=str(run_dir), name="tb", version="", **purge),
        callbacks=callbacks,
        enable_checkpointing=False,  # ours: Checkpointer, with the replay buffer
        enable_progress_bar=bool(t.progress_bar),
        enable_model_summary=False,
        num_sanity_val_steps=0,
        log_every_n_steps=t.log_every_updates,
        deterministic=t.deterministic,
    )
    trainer.fit(agent, loader)
    return trainer


@hydra.main(config_path=CONFIG_DIR, config_name="config", version_base="1.3")
def main(cfg: DictConfig) -> None:
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    try:
        validate(cfg)  # cli() checked it already, unless a non-basic sweeper made this job
        train(cfg, run_dir)
    except SimSRError as err:
        print(f"simsr: error: {one_line(err)}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    # Bad input: one line on stderr, exit 2, before Hydra creates or writes any run directory.
    cli(main, CONFIG_DIR, "config")
