//! The overlap share (`RenderScene::overlaps`: the larger share of one view's visible
//! surface the other sees) of every pair of the rendered city scene of SEED at 800x600,
//! one `image1 image2 share` line per pair. Usage: `cargo run --release --example
//! scene_overlaps -- SEED`.
use tiepoint::synthetic::export::{SceneKind, SceneSpec};
use tiepoint::synthetic::render::RenderScene;
fn main() -> anyhow::Result<()> {
    let seed: u64 = std::env::args().nth(1).unwrap().parse()?;
    let SceneSpec::City(options) = SceneSpec::scaled(SceneKind::City, 800, 600, seed) else {
        anyhow::bail!("city")
    };
    let scene = RenderScene::generate(&options)?;
    for ((a, b), s) in scene.overlaps() {
        println!(
            "{} {} {:.4}",
            scene.cameras[a].name, scene.cameras[b].name, s
        );
    }
    Ok(())
}
