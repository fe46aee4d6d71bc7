use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::learn::consistency::consistency;

#[test]
fn rules_draw_the_boundaries_they_say() {
    let at = |front: f64, rear: f64, speed: f64| Context::new([front, rear, speed]).unwrap();
    let conjunction = Rule::Conjunction {
        rear_m: 30.0,
        front_m: 60.0,
    };
    assert_eq!(
        conjunction.wanted(&at(50.0, 40.0, 90.0)),
        Action::LaneChange
    );
    assert_eq!(conjunction.wanted(&at(70.0, 40.0, 90.0)), Action::LaneKeep);
    assert_eq!(conjunction.wanted(&at(50.0, 20.0, 90.0)), Action::LaneKeep);
    // 1.2 s behind a car at 90 km/h is 30 m.
    let time_gap = Rule::TimeGap {
        seconds: 1.2,
        front_m: 80.0,
    };
    assert_eq!(time_gap.wanted(&at(50.0, 31.0, 90.0)), Action::LaneChange);
    assert_eq!(time_gap.wanted(&at(50.0, 29.0, 90.0)), Action::LaneKeep);
    assert_eq!(time_gap.wanted(&at(50.0, 31.0, 100.0)), Action::LaneKeep);
}

#[test]
fn the_fleet_answers_consistently_and_unreliable_drivers_do_not() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for driver in fleet().iter().step_by(5) {
        let events = session(driver, "d", 0, 180, &mut rng);
        let ratio = consistency(events.iter().map(|(_, f)| f)).ratio().unwrap();
        assert!(ratio > 0.75, "{driver:?}: {ratio}");
        assert!(events.iter().all(|(_, f)| f.propensity == Some(0.5)));
    }
    for driver in unreliable(7) {
        let events = session(&driver, "u", 0, 400, &mut rng);
        let ratio = consistency(events.iter().map(|(_, f)| f)).ratio().unwrap();
        assert!(ratio < 0.62, "{driver:?}: {ratio}");
    }
}

#[test]
fn a_drifting_driver_answers_by_the_new_rule_after_the_change() {
    for change in [Change::Shift, Change::Reversal] {
        let driver = drifting(change, 3, 100)[1];
        let (old, new) = (driver.rule_at(99), driver.rule_at(100));
        assert_ne!(old, new);
        assert_eq!(driver.rule_at(0), driver.rule);
    }
    assert_eq!(drifting(Change::None, 3, 100)[1].changed, None);
}
