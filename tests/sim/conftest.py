"""The lockstep simulator tests belong to the fast tier (`pytest -m fast`), but for the repetitions, which run
with the whole suite: the short Monte Carlo (its trials flown twice), and the failsafe flights' further seeds (the
tier keeps seed 1 of each)."""

from tests.tiers import marking

FURTHER_SEEDS = {
    "test_a_follower_with_downlink_loss_only_is_held_and_avoided": range(2, 7),
    "test_latency_switched_on_in_formation_flight_makes_all_hold": range(2, 5),
    "test_a_follower_whose_link_turns_slow_in_flight_is_held_and_avoided": range(2, 4),
    "test_a_follower_held_in_the_middle_of_a_9_vehicle_square_is_avoided": range(2, 4),
}

pytest_collection_modifyitems = marking(__file__, "fast", files={"test_lockstep.py"}, leave_out={
    "test_a_short_seeded_monte_carlo_runs_and_repeats",
    *(f"{name}[{seed}]" for name, seeds in FURTHER_SEEDS.items() for seed in seeds),
})  # fmt: skip
