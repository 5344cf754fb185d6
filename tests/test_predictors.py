import torch as th

from sb3_mbrl.common.predictors import PlanConditionalPredictor


def make_predictor(plan_range=5, predict_delta=True):
    th.manual_seed(0)
    predictor = PlanConditionalPredictor(3, 2, plan_range, net_arch=[16, 16], predict_delta=predict_delta)
    predictor.obs_normalizer.mean.uniform_(-1, 1)
    predictor.target_normalizer.std.uniform_(0.5, 2.0)
    return predictor


def test_intermediate_variant_with_full_range_equals_plain_model():
    predictor = make_predictor()
    states, actions = th.randn(7, 3), th.rand(7, 5, 2) * 2 - 1
    plain = predictor(states, actions)
    explicit = predictor(states, actions, n_steps=th.full((7,), 5))
    assert th.equal(plain[0], explicit[0]) and th.equal(plain[1], explicit[1])


def test_short_chunks_are_zero_padded_and_told_their_length():
    predictor = make_predictor()
    states, actions = th.randn(4, 3), th.rand(4, 2, 2)
    padded = th.cat([actions, th.zeros(4, 3, 2)], dim=1)
    short = predictor(states, actions)
    assert th.equal(short[0], predictor(states, padded, n_steps=2)[0])
    assert not th.allclose(short[0], predictor(states, padded)[0])  # R' is an input: not the same as 5 steps


def test_rollout_applies_f_r_ceil_h_over_r_times():
    # F_H for H = 13, R = 5: chunks of 5, 5 and 3 actions, rewards summed
    for predict_delta in (True, False):
        predictor = make_predictor(predict_delta=predict_delta)
        states, plans = th.randn(6, 3), th.rand(6, 13, 2) * 2 - 1
        rollout = predictor.rollout(states, plans)
        final, total = rollout.final_states, rollout.returns
        s1, r1, _ = predictor(states, plans[:, :5])
        s2, r2, _ = predictor(s1, plans[:, 5:10])
        s3, r3, _ = predictor(s2, plans[:, 10:])
        assert th.allclose(final[:, 0], s3) and th.allclose(total[:, 0], r1 + r2 + r3)


def test_acp_is_range_one():
    predictor = make_predictor(plan_range=1)
    states, plans = th.randn(2, 3), th.rand(2, 4, 2)
    expected = states
    for t in range(4):
        expected, _, _ = predictor(expected, plans[:, t : t + 1])
    assert th.allclose(predictor.rollout(states, plans).final_states[:, 0], expected)
