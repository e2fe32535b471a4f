"""What the world model believes (issue 14): on one recorded chunk, the real observations, the
posterior's reconstructions (the decoder's mean at the filtered state u_t, h_t) and open-loop
imagination (filter the first `context` rows, then roll the state prior p_theta(u_t|h_t) forward
under the recorded actions, decoding each step), with the policy prior's and posterior's action
means at the filtered states against the recorded actions. A PNG for state runs, a GIF (and a
PNG of the actions) for pixel runs, written at each evaluation beside the test-episode GIF
(train.py; --no-video turns both off); plot.py --beliefs draws one from a checkpoint, for pixel
runs as a still strip of frames (pixel_strip).
"""
import numpy as np
import torch

from rssm import get_feat


@torch.no_grad()
def believe(nets, batch, context=5):
    """batch: one chunk, tensors (1, L, ...) as Agent.batch_to_torch makes them (row t holds
    o_t, a_{t-1}). Returns numpy arrays over the L rows: real o_t, posterior reconstruction,
    open-loop prediction (equal to the reconstruction for the first `context` rows), in the
    observation's own units; recorded a_t (L-1 rows) and the prior's and posterior's means."""
    obs, act = batch["obs"], batch["action"]
    L = act.shape[1]
    assert obs.shape[0] == 1 and 0 < context < L, (obs.shape, context)
    posts, _ = nets.rssm.observe(nets.posterior_input(nets.standardize(obs)), act)
    recon = nets.decoder(get_feat(posts))                                  # (1, L, ...)
    state = type(posts)(*(x[:, context - 1] for x in posts))
    imagined = [recon[:, t] for t in range(context)]
    for t in range(context, L):  # p_theta(u_t | h_t), h_t = f(h_{t-1}, u_{t-1}, a_{t-1})
        state = nets.rssm.img_step(state, act[:, t])
        imagined.append(nets.decoder(get_feat(state)))
    feat = get_feat(posts)[:, :-1]  # a_t sits in row t+1
    return {"real": _units(nets, nets.standardize(obs))[0], "recon": _units(nets, recon)[0],
            "open_loop": _units(nets, torch.stack(imagined, 1))[0],
            "action": act[0, 1:].cpu().numpy(),
            "prior_action": nets.prior_action(feat)[0].cpu().numpy(),
            "posterior_action": nets.posterior_action(feat)[0].cpu().numpy(),
            "context": context}


def believe_episode(agent, episode, rows, key):
    """believe() on the first `rows` rows of one episode (numpy, replay.py's format), from its
    true start, as `agent` (Agent.batch_to_torch) sees observations under `key`."""
    rows = min(rows, len(episode["action"]))
    chunk = agent.batch_to_torch({k: v[None, :rows] for k, v in episode.items()}, key)
    return believe(agent.nets, chunk, context=min(5, rows - 1))


def _units(nets, x):
    """The networks' space back to the observation's: states un-standardised, images [0, 1]."""
    if nets.pixels:
        return (x + 0.5).clamp(0, 1).cpu().numpy()
    return (x * nets.standardize.std + nets.standardize.mean).cpu().numpy()


def plot_state_beliefs(belief, names, out, dims=8):
    """PNG: top row, the `dims` state dimensions that vary most in the chunk, real against
    reconstructed against open-loop predicted, a line where imagination starts; bottom row, the
    actions, recorded against the policy prior's and posterior's means."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    real = belief["real"]
    shown = np.argsort(-real.std(0))[:dims]
    A = belief["action"].shape[1]
    cols = max(len(shown), A)
    fig, axes = plt.subplots(2, cols, figsize=(2.4 * cols, 5.0), squeeze=False)
    t = np.arange(len(real))
    for ax, d in zip(axes[0], shown):
        ax.plot(t, real[:, d], "k-", lw=1, label="real o_t")
        ax.plot(t, belief["recon"][:, d], "C0--", lw=1, label="posterior reconstruction")
        ax.plot(t, belief["open_loop"][:, d], "C3:", lw=1.2, label="open loop (prior)")
        ax.axvline(belief["context"] - 0.5, color="0.6", lw=0.8)
        ax.set_title(names[d], fontsize=8)
    for i, ax in enumerate(axes[1][:A]):
        _actions(ax, t[:-1], belief, i)
        ax.set_title(f"action[{i}]", fontsize=8)
        ax.set_xlabel("step in chunk", fontsize=8)
    for ax in [*axes[0][len(shown):], *axes[1][A:]]:
        ax.set_visible(False)
    axes[0][0].legend(fontsize=6)
    axes[1][0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def _actions(ax, t, belief, i):
    """Action dimension i: recorded, and the policies' means where the agent trains them."""
    ax.plot(t, belief["action"][:, i], "k-", lw=1, label="recorded a_t")
    for key, style, label in (("prior_action", "C2--", "policy prior mean"),
                              ("posterior_action", "C1:", "policy posterior mean")):
        if belief.get(key) is not None:
            ax.plot(t, belief[key][:, i], style, lw=1.1, label=label)


def plot_actions(belief, out):
    """Small PNG: each action dimension over the chunk, recorded against the policy prior's and
    posterior's means at the filtered states (for pixel runs, beside the belief video)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    A = belief["action"].shape[1]
    fig, axes = plt.subplots(1, A, figsize=(2.2 * A, 2.2), squeeze=False)
    t = np.arange(len(belief["action"]))
    for i, ax in enumerate(axes[0]):
        _actions(ax, t, belief, i)
        ax.set_title(f"action[{i}]", fontsize=8)
    axes[0][0].legend(fontsize=5)
    fig.tight_layout()
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def belief_frames(chunks):
    """Frames (L, 3 * 64 + 4, n * 66, 3) uint8 of pixel beliefs side by side: one column per
    chunk, rows real, posterior reconstruction, open loop; from the first imagined step on, a
    red bar under the open-loop row marks imagination."""
    L = min(len(b["real"]) for b in chunks)
    frames = []
    for t in range(L):
        columns = []
        for b in chunks:
            rows = [b[k][t] for k in ("real", "recon", "open_loop")]
            bar = np.zeros((4, 64, 3))
            if t >= b["context"]:
                bar[1:3, :, 0] = 1.0
            columns.append(np.concatenate([*rows, bar], 0))
            columns.append(np.ones((columns[-1].shape[0], 2, 3)))  # a white gap between chunks
        frames.append((np.concatenate(columns[:-1], 1) * 255).astype(np.uint8))
    return np.stack(frames)


def strip_image(belief, every=5, columns=10):
    """(3 * 64, n * 64, 3) floats: real, reconstruction and open-loop frames in rows, at the
    steps 0, every, 2 * every, ... (n of them, at most `columns`); returns (image, steps)."""
    steps = list(range(0, len(belief["real"]), every))[:columns]
    rows = ("real", "recon", "open_loop")
    image = np.concatenate([np.concatenate([belief[k][t] for t in steps], 1) for k in rows], 0)
    return image, steps


def pixel_strip(belief, out, every=5, columns=10):
    """Still PNG of one pixel chunk: rows real, posterior reconstruction, open loop; one column
    every `every` steps, `columns` of them; a red line before the first imagined column."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    image, steps = strip_image(belief, every, columns)
    size = belief["real"].shape[1]
    fig, ax = plt.subplots(figsize=(1.0 * len(steps), 3.3))
    ax.imshow(image)
    first = next((i for i, t in enumerate(steps) if t >= belief["context"]), None)
    if first is not None:
        ax.axvline(first * size - 0.5, color="red", lw=2)
    ax.set_xticks([(i + 0.5) * size for i in range(len(steps))], [f"t={t}" for t in steps],
                  fontsize=7)
    ax.set_yticks([(i + 0.5) * size for i in range(3)],
                  ["real", "posterior\nreconstruction", f"open loop\n(from t={belief['context']})"],
                  fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
