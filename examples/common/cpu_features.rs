//! What the feature trials set up alike: the CPU backend on the resolved weights, the
//! match store opened for those weights, and the sources of a folder's images.
use std::path::Path;

use tiepoint::matcher::device::{self, Device};
use tiepoint::matcher::features::{Extractor, FeatureCache, ImageSource};
use tiepoint::matcher::network::xfeat::XFeat;
use tiepoint::matcher::network::StateDict;
use tiepoint::matcher::store::MatchStore;

pub struct CpuFeatures {
    pub device: device::Compute,
    pub store: Option<MatchStore>,
    pub sources: Vec<ImageSource>,
}

/// The images `names` under `images`, with the store at `store` when given.
pub fn cpu_features(
    images: &Path,
    names: &[String],
    store: Option<&Path>,
) -> anyhow::Result<CpuFeatures> {
    let weights = tiepoint::matcher::weights_path::resolve_weights(None)?;
    let state_dict = StateDict::load(&weights)?;
    let net = XFeat::from_state_dict(&state_dict)?;
    let bytes = std::fs::read(&weights)?;
    let device = device::open(Device::Cpu, net, &state_dict)?;
    let store = store
        .map(|s| MatchStore::open(s, tiepoint::util::hash::fnv1a64(&bytes)))
        .transpose()?;
    let sources = names
        .iter()
        .map(|n| ImageSource {
            name: n.clone(),
            path: images.join(n),
        })
        .collect();
    Ok(CpuFeatures {
        device,
        store,
        sources,
    })
}

impl CpuFeatures {
    /// An extractor over the sources, reading and keeping features in the store.
    pub fn extractor(&self) -> Extractor<'_> {
        Extractor::new(
            self.device.backend(),
            self.sources.clone(),
            self.store.as_ref().map(|s| s as &dyn FeatureCache),
        )
    }
}
