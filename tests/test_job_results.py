"""The typed results of the dataset job (datagen.generation.job): their dicts are the on-disk rows."""

from datagen.generation.job import DriveStats, RawRow, RawSpec, WriteResult, failure_row

SPEC = RawSpec(index=7, slot="3", spawn=12, seed=1001, driver="calm", driver_seed=99)


def test_a_failure_row_is_the_spec_plus_outcome():
    d = failure_row(SPEC, "invalid_spawn", "overlaps car_x").to_dict()
    assert d == {"index": 7, "slot": "3", "spawn": 12, "seed": 1001, "driver": "calm", "driver_seed": 99,
                 "outcome": "invalid_spawn", "reason": "overlaps car_x", "shots": None}
    assert RawRow.from_dict(d) == failure_row(SPEC, "invalid_spawn", "overlaps car_x")


def test_a_driven_row_round_trips_with_its_key_order():
    drive = DriveStats(gear_shifts=2, motion_shots=3, num_frames=120, frame_start=3, frame_end=110, slice_frames=108,
                       avg_speed_kmh=3.2, traj_len_m=15.5, duration_s=21.4, episode_s=24.0, pos_err_m=0.1,
                       yaw_err_deg=0.4, min_clearance_m=0.35, replans=1, start_rel=[1.0, -6.0, 0.2], plan_s=0.3,
                       wall_s=1.2, profile={"name": "calm"})
    row = RawRow(SPEC, "success", "", 3, drive)
    d = row.to_dict()
    assert list(d)[:10] == ["index", "slot", "spawn", "seed", "driver", "driver_seed", "outcome", "reason", "shots",
                            "gear_shifts"]
    assert list(d)[-1] == "profile" and len(d) == 27
    assert RawRow.from_dict(d) == row


def test_write_result_dicts():
    assert WriteResult(error="boom").to_dict() == {"error": "boom"}
    ok = WriteResult("ep0001", 1234, 56, 0.5)
    assert ok.to_dict() == {"episode_id": "ep0001", "bytes": 1234, "frames": 56, "wall_s": 0.5}
    assert WriteResult.from_dict(ok.to_dict()) == ok
