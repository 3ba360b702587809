//! Wall time of `tiepoint match` by stage, for the end-of-run summary and
//! `--stats_path` (`stage_seconds`).
//!
//! Decided: the stages are exclusive, so their shares add up to the run. The
//! feature stages (decoding, backbone, feature store) are timed where they happen,
//! inside the extractor. The searches are timed as a whole, minus the feature time
//! spent inside them. Pairs are matched one after another, so that difference is the
//! search's own. "other" is the rest of the run: weights, image registration, the
//! pair list.
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// A stage of the match job.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// Choosing the pairs (`--pairs`): the retrieval's features and its small matches
    /// included, which run on an extractor of their own before the matching.
    PairSelection,
    Decode,
    Backbone,
    FeatureStore,
    Coarse,
    RotationSearch,
    ScaleSearch,
    Fine,
    Subpixel,
    PairStore,
    TrackConnection,
    ViewGraph,
    VerifyAndWrite,
}

impl Stage {
    pub const ALL: [Stage; 13] = [
        Stage::PairSelection,
        Stage::Decode,
        Stage::Backbone,
        Stage::FeatureStore,
        Stage::Coarse,
        Stage::RotationSearch,
        Stage::ScaleSearch,
        Stage::Fine,
        Stage::Subpixel,
        Stage::PairStore,
        Stage::TrackConnection,
        Stage::ViewGraph,
        Stage::VerifyAndWrite,
    ];

    /// The stages timed inside the extractor.
    pub const FEATURES: [Stage; 3] = [Stage::Decode, Stage::Backbone, Stage::FeatureStore];

    /// The name in the summary and the JSON key.
    pub fn name(self) -> &'static str {
        match self {
            Stage::PairSelection => "pair selection",
            Stage::Decode => "image decoding",
            Stage::Backbone => "backbone",
            Stage::FeatureStore => "feature store",
            Stage::Coarse => "coarse matching",
            Stage::RotationSearch => "rotation search",
            Stage::ScaleSearch => "scale search",
            Stage::Fine => "fine matching",
            Stage::Subpixel => "sub-pixel stage",
            Stage::PairStore => "pair store",
            Stage::TrackConnection => "track connection",
            Stage::ViewGraph => "view-graph check",
            Stage::VerifyAndWrite => "verification and writing",
        }
    }
}

/// Accumulated wall time per stage (shared across threads).
#[derive(Debug, Default)]
pub struct StageTimes {
    nanos: [AtomicU64; Stage::ALL.len()],
}

impl StageTimes {
    pub fn add(&self, stage: Stage, elapsed: Duration) {
        let nanos = u64::try_from(elapsed.as_nanos()).unwrap_or(u64::MAX);
        self.nanos[stage as usize].fetch_add(nanos, Ordering::Relaxed);
    }

    /// Runs `f`, adding its wall time to `stage`.
    pub fn time<T>(&self, stage: Stage, f: impl FnOnce() -> T) -> T {
        let start = Instant::now();
        let out = f();
        self.add(stage, start.elapsed());
        out
    }

    pub fn seconds(&self, stage: Stage) -> f64 {
        self.nanos[stage as usize].load(Ordering::Relaxed) as f64 * 1e-9
    }

    /// The seconds of `stages` together.
    pub fn sum(&self, stages: &[Stage]) -> f64 {
        stages.iter().map(|&s| self.seconds(s)).sum()
    }

    /// Runs `f`, a stage that also obtains features: its wall time minus the
    /// feature stages' time it spent goes to `stage`.
    pub fn time_excluding_features<T>(&self, stage: Stage, f: impl FnOnce() -> T) -> T {
        let start = Instant::now();
        let features_before = self.sum(&Stage::FEATURES);
        let out = f();
        let own = start.elapsed().as_secs_f64() - (self.sum(&Stage::FEATURES) - features_before);
        self.add(stage, Duration::from_secs_f64(own.max(0.0)));
        out
    }

    /// `(name, seconds)` of every stage, then "other" for the rest of `total`.
    pub fn rows(&self, total: Duration) -> Vec<(&'static str, f64)> {
        let mut rows: Vec<(&'static str, f64)> = Stage::ALL
            .iter()
            .map(|&s| (s.name(), self.seconds(s)))
            .collect();
        let timed: f64 = rows.iter().map(|r| r.1).sum();
        rows.push(("other", (total.as_secs_f64() - timed).max(0.0)));
        rows
    }

    /// The summary table: seconds and share of the run per stage.
    pub fn table(&self, total: Duration) -> String {
        let total_s = total.as_secs_f64();
        let mut out = format!("time by stage ({total_s:.1} s):\n");
        for (name, s) in self.rows(total) {
            let share = if total_s > 0.0 {
                100.0 * s / total_s
            } else {
                0.0
            };
            out.push_str(&format!("  {name:<26} {s:>9.2} s  {share:>5.1} %\n"));
        }
        out
    }

    /// `{"stage name": seconds, ..., "other": seconds, "total": seconds}`.
    pub fn to_json(&self, total: Duration) -> serde_json::Value {
        let mut map = serde_json::Map::new();
        for (name, s) in self.rows(total) {
            map.insert(name.to_string(), serde_json::json!(s));
        }
        map.insert("total".into(), serde_json::json!(total.as_secs_f64()));
        serde_json::Value::Object(map)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shares_add_up_to_the_total_and_searches_exclude_feature_time() {
        let t = StageTimes::default();
        t.add(Stage::Backbone, Duration::from_millis(300));
        // A search of 50 ms wall of which 30 ms obtaining features.
        let outer = Instant::now();
        t.time_excluding_features(Stage::RotationSearch, || {
            t.add(Stage::Backbone, Duration::from_millis(30));
            std::thread::sleep(Duration::from_millis(50));
        });
        let outer = outer.elapsed().as_secs_f64();
        // At least the 50 ms slept less the 30 ms of features, at most the wall
        // time around the call less those 30 ms.
        let search = t.seconds(Stage::RotationSearch);
        assert!(
            search >= 0.020 - 1e-6 && search <= outer - 0.030 + 1e-6,
            "{search} of {outer}"
        );
        let total = Duration::from_secs(1);
        let rows = t.rows(total);
        let sum: f64 = rows.iter().map(|r| r.1).sum();
        assert!((sum - 1.0).abs() < 1e-9, "{rows:?}");
        let json = t.to_json(total);
        assert!((json["backbone"].as_f64().unwrap() - 0.33).abs() < 1e-9);
        assert_eq!(json["total"].as_f64().unwrap(), 1.0);
    }
}
