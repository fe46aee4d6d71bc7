//! One copy in memory of each population version that served models were blended with.
//! Every user trained beside population version v carries a copy of it in their published
//! model (frozen there, so that their decisions change only when their model does); read back
//! from the store, 100 000 users' models would hold 100 000 equal copies.

use std::collections::VecDeque;
use std::sync::Mutex;

use crate::learn::model::Model;
use crate::store::models::ServedPolicy;

/// Population versions kept: retrains spread the fleet's models over the latest few.
const KEPT: usize = 8;

/// The recent population versions met in served models.
#[derive(Debug, Default)]
pub struct SharedPriors {
    recent: Mutex<VecDeque<(i64, Model)>>,
}

impl SharedPriors {
    /// `policy`, its prior replaced by the copy already held of the same version with the
    /// same parameters (or held from now on, for a version not met before).
    pub fn share(&self, policy: ServedPolicy) -> ServedPolicy {
        let Some((version, prior)) = policy.policy.prior() else {
            return policy;
        };
        let mut recent = self.recent.lock().unwrap_or_else(|p| p.into_inner());
        match recent.iter().find(|(v, _)| *v == version) {
            Some((_, kept)) if kept == prior => ServedPolicy {
                version: policy.version,
                policy: policy.policy.sharing_prior(kept),
            },
            // A version with other parameters (another database's, say): kept as it came.
            Some(_) => policy,
            None => {
                if recent.len() == KEPT {
                    recent.pop_front();
                }
                recent.push_back((version, prior.clone()));
                policy
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::learn::features::Basis;
    use crate::learn::model::{Blend, LogisticModel};

    fn logistic(w: f64) -> Model {
        Model::Logistic(Arc::new(
            LogisticModel::new(Basis::Grid, vec![w; Basis::Grid.len()]).unwrap(),
        ))
    }

    fn blended(personal: f64, population: f64, version: i64) -> ServedPolicy {
        ServedPolicy {
            version: 3,
            policy: Model::Blend(Arc::new(Blend {
                personal: logistic(personal),
                population: logistic(population),
                population_version: version,
                weight: 0.5,
            })),
        }
    }

    fn prior_weights(p: &ServedPolicy) -> *const LogisticModel {
        match p.policy.prior() {
            Some((_, Model::Logistic(m))) => Arc::as_ptr(m),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn models_blended_with_one_version_share_its_copy_and_stay_equal() {
        let priors = SharedPriors::default();
        let first = priors.share(blended(1.0, 0.5, 7));
        let (a, b) = (blended(2.0, 0.5, 7), blended(3.0, 0.5, 7));
        let (shared_a, shared_b) = (priors.share(a.clone()), priors.share(b.clone()));
        assert_eq!((&shared_a, &shared_b), (&a, &b), "the same models");
        assert_eq!(prior_weights(&shared_a), prior_weights(&first));
        assert_eq!(prior_weights(&shared_b), prior_weights(&first));
        // Another version, or the same version with other parameters, keeps its own.
        let other = blended(2.0, 0.25, 7);
        assert_ne!(
            prior_weights(&priors.share(other.clone())),
            prior_weights(&first)
        );
        assert_eq!(priors.share(other.clone()), other);
        let newer = priors.share(blended(2.0, 0.5, 8));
        assert_ne!(prior_weights(&newer), prior_weights(&first));
        let plain = ServedPolicy {
            version: 1,
            policy: logistic(1.0),
        };
        assert_eq!(priors.share(plain.clone()), plain);
    }
}
