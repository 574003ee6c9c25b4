"""The reference policies' training loss (``policy.decision_loss``, ``ViewReadouts``) and MLP input norm."""

import torch

from myrmb_data.judges.policy import (
    GroupNorm,
    Policy,
    PolicyConfig,
    ViewReadouts,
    decision_loss,
    mean_loss,
    neg_log_likelihood,
    readout_loss,
)
from myrmb_data.tasks import task_spec

HEAD = task_spec("low").head
ACTION_DIM = HEAD.dim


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
    expected = (torch.tanh(out[:, :ACTION_DIM]) - a).pow(2).sum(1) - HEAD.log_prob(out, a)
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


def test_groupnorm_matches_torchs_on_channels_last_input_in_values_gradients_and_layout():
    # policy.GroupNorm takes a contiguous detour for speed when gradients flow; it must compute what
    # nn.GroupNorm computes and hand the next convolution a channels-last tensor, as before.
    torch.manual_seed(0)
    ours, plain = GroupNorm(8, 32), torch.nn.GroupNorm(8, 32)
    with torch.no_grad():
        ours.weight.uniform_(0.5, 1.5), ours.bias.uniform_(-0.5, 0.5)
    plain.load_state_dict(ours.state_dict())
    x = (torch.randn(4, 32, 9, 7) * 3 + 1).contiguous(memory_format=torch.channels_last)
    xa, xb = x.clone().requires_grad_(True), x.clone().requires_grad_(True)
    ya, yb = ours(xa), plain(xb)
    assert ya.is_contiguous(memory_format=torch.channels_last) and not ya.is_contiguous()
    torch.testing.assert_close(ya, yb)
    g = torch.randn_like(ya)
    ya.backward(g), yb.backward(g)
    torch.testing.assert_close(xa.grad, xb.grad)
    torch.testing.assert_close(ours.weight.grad, plain.weight.grad)
    torch.testing.assert_close(ours.bias.grad, plain.bias.grad)
    with torch.no_grad():  # inference keeps torch's own kernel (and its layout)
        torch.testing.assert_close(ours(x), plain(x))
        assert ours(x).is_contiguous(memory_format=torch.channels_last)


def test_the_judges_resnets_use_the_fast_groupnorm():
    net = Policy(PolicyConfig.for_task("low")).encoder.nets["wrist45"]
    norms = [m for m in net.modules() if isinstance(m, torch.nn.GroupNorm)]
    assert norms and all(type(m) is GroupNorm for m in norms)


def test_a_cached_judge_of_older_training_code_is_retrained_not_reused(monkeypatch):
    from myrmb_data.judges import reference as reference_policy
    from myrmb_data.sources import get_source
    from myrmb_data.tasks.presets import get_preset

    train = get_preset("tiny").policy("low")
    source = get_source("synthetic")
    key = reference_policy.cache_key("low", source, 0, train)
    assert reference_policy.cache_key("low", source, 0, train) == key
    monkeypatch.setattr(reference_policy, "TRAINING_REVISION", reference_policy.TRAINING_REVISION - 1)
    assert reference_policy.cache_key("low", source, 0, train) != key


def test_a_narrow_resnet_is_torchvisions_resnet18_at_the_papers_width():
    # torchvision builds ResNet-18 at width 64 only; the narrow one the tiny presets train is assembled
    # from its blocks. At width 64 the assembly must be torchvision's network: same parameter names and
    # shapes, the same output for the same weights, and initialised from the same distributions.
    import torchvision

    from myrmb_data.judges.policy import NarrowResNet18, resnet18_gn

    torch.manual_seed(0)
    ours, theirs = NarrowResNet18(64).eval(), resnet18_gn().eval()
    assert isinstance(theirs, torchvision.models.ResNet)
    shapes = {k: v.shape for k, v in theirs.state_dict().items()}
    assert {k: v.shape for k, v in ours.state_dict().items()} == shapes
    ours.load_state_dict(theirs.state_dict())
    x = torch.randn(2, 3, 64, 64)
    with torch.no_grad():
        torch.testing.assert_close(ours(x), theirs(x))
    torch.manual_seed(1)
    fresh = NarrowResNet18(64)
    for name in ("conv1.weight", "layer3.0.conv2.weight"):  # kaiming-normal, fan-out: std sqrt(2 / fan_out)
        w = fresh.state_dict()[name]
        assert abs(w.std().item() / (2 / (w.shape[0] * w.shape[2] * w.shape[3])) ** 0.5 - 1) < 0.05
    assert torch.equal(fresh.bn1.weight, torch.ones(64)) and torch.equal(fresh.bn1.bias, torch.zeros(64))


def test_the_narrow_resnets_blocks_are_torchvisions_to_the_bit(monkeypatch):
    # policy.BasicBlock is written out (importing torchvision costs seconds); a judge built from it must
    # be the one torchvision's block builds under the same seed, weight for weight
    from torchvision.models import resnet

    from myrmb_data.judges import policy

    torch.manual_seed(3)
    ours = policy.NarrowResNet18(16).eval()
    monkeypatch.setattr(policy, "BasicBlock", resnet.BasicBlock)
    torch.manual_seed(3)
    theirs = policy.NarrowResNet18(16).eval()
    assert type(theirs.layer2[0]) is resnet.BasicBlock and type(ours.layer2[0]) is not resnet.BasicBlock
    a, b = ours.state_dict(), theirs.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    x = torch.randn(2, 3, 64, 64)
    ours(x).square().sum().backward()
    theirs(x).square().sum().backward()
    grads = [(p.grad, q.grad) for p, q in zip(ours.parameters(), theirs.parameters(), strict=True)]
    assert all(torch.equal(g, h) for g, h in grads)  # training takes the same steps too
    with torch.no_grad():
        assert torch.equal(ours(x), theirs(x))


def test_the_width_sizes_every_view_feature_and_is_kept_by_the_config():
    torch.manual_seed(0)
    cfg = PolicyConfig.for_task("low", width=16)
    supervised = ViewReadouts(Policy(cfg)).eval()
    views, features = supervised.policy.views_and_features(_batch())
    assert [f.shape for f in views] == [(4, 128)] * 2 and features.shape == (4, 2 * 128 + 64)
    net = supervised.policy.encoder.nets["wrist45"]
    assert net.layer1[0].conv1.out_channels == 16 and net.layer4[1].conv2.out_channels == 128
    assert net.bn1.num_groups == 16 and net.layer2[0].bn1.num_groups == 32  # one group per channel below 32
    assert PolicyConfig(**cfg.to_dict()) == cfg
    old = {k: v for k, v in PolicyConfig.for_task("low").to_dict().items() if k != "width"}
    assert PolicyConfig(**old).width == 64  # a checkpoint written before widths existed is the paper's
