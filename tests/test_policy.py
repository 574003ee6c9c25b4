"""The reference policies' training loss (``policy.decision_loss``, ``ViewReadouts``) and MLP input norm."""

import torch

from myrmb_data.policy import (
    ACTION_DIM,
    Policy,
    PolicyConfig,
    ViewReadouts,
    decision_loss,
    mean_loss,
    neg_log_likelihood,
    readout_loss,
    tanh_gaussian_log_prob,
)


def _batch(n: int = 4) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return {
        "images/wrist45": torch.randint(0, 256, (n, 32, 32, 3), generator=g, dtype=torch.uint8),
        "images/wrist225": torch.randint(0, 256, (n, 32, 32, 3), generator=g, dtype=torch.uint8),
        "z": torch.rand(n, generator=g),
        "action": torch.rand(n, ACTION_DIM, generator=g) * 1.6 - 0.8,
    }


def test_action_loss_is_squared_error_of_the_mean_plus_the_std_nll_around_it():
    cfg = PolicyConfig.for_task("low")
    out = torch.randn(4, 2 * ACTION_DIM)
    batch = _batch()
    a = batch["action"]
    expected = (torch.tanh(out[:, :ACTION_DIM]) - a).pow(2).sum(1) - tanh_gaussian_log_prob(out, a)
    assert torch.allclose(decision_loss(cfg, out, batch), expected)


def test_the_features_learn_from_the_mean_error_only():
    # Changing the log-std rows of the head changes the loss but not the gradient that reaches the
    # encoder: the std is a readout, as the loss's docstring says.
    torch.manual_seed(0)
    policy = Policy(PolicyConfig.for_task("low"))
    batch = _batch()

    def encoder_grad():
        policy.zero_grad()
        out, _ = policy(batch)
        decision_loss(policy.cfg, out, batch).mean().backward()
        return policy.z_fc.weight.grad.clone(), float(policy.head.weight.grad[ACTION_DIM:].abs().sum())

    before, std_grad = encoder_grad()
    with torch.no_grad():
        policy.head.weight[ACTION_DIM:] += 0.5
        policy.head.bias[ACTION_DIM:] -= 1.0
    after, _ = encoder_grad()
    assert std_grad > 0  # the std is still trained
    assert torch.allclose(before, after, atol=1e-7)


def test_skills_keep_cross_entropy():
    cfg = PolicyConfig.for_task("high")
    logits = torch.randn(5, 4)
    batch = {"skill": torch.tensor([0, 1, 2, 3, 0])}
    assert torch.equal(decision_loss(cfg, logits, batch), neg_log_likelihood(cfg, logits, batch))


def test_view_readouts_add_each_views_loss_and_reach_every_encoder_directly():
    torch.manual_seed(0)
    supervised = ViewReadouts(Policy(PolicyConfig.for_task("low")))
    batch = _batch()
    (head, readouts), emb = supervised(batch)
    out, same_emb = supervised.policy(batch)
    assert torch.allclose(head, out) and torch.allclose(emb, same_emb)  # the policy is unchanged by it
    assert [r.shape for r in readouts] == [(4, ACTION_DIM)] * 2
    cfg = supervised.policy.cfg
    expected = (
        decision_loss(cfg, head, batch).mean()
        + ((mean_loss(cfg, readouts[0], batch) + mean_loss(cfg, readouts[1], batch)) / 2).mean()
    )
    assert torch.allclose(readout_loss(cfg, (head, readouts), batch), expected)
    # with the decision head silenced, each view's network still learns, through its own readout
    with torch.no_grad():
        supervised.policy.head.weight.zero_()
    supervised.zero_grad()
    readout_loss(cfg, supervised(batch)[0], batch).backward()
    for v in cfg.views:
        assert supervised.policy.encoder.nets[v].conv1.weight.grad.abs().sum() > 0
    assert not any(k.startswith("readouts") for k in supervised.policy.state_dict())


def test_the_mlp_sees_its_input_normalised_per_sample():
    # A constant offset or scale of every feature of a sample does not reach the embedding: the view
    # features' shared mean (0.8 at initialisation, against a spread of 0.07) cannot drown the cues.
    torch.manual_seed(0)
    policy = Policy(PolicyConfig.for_task("low")).eval()
    x = policy.features(_batch())
    with torch.no_grad():
        assert torch.allclose(policy.trunk(x), policy.trunk(3 * x + 5), atol=1e-5)
        assert not torch.allclose(policy.mlp(x), policy.mlp(3 * x + 5), atol=1e-3)
