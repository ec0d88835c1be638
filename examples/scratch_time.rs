use burn::tensor::{Device, Tensor, TensorData};
use std::time::Instant;
use vista::model::vista::VistaConfig;
fn main() {
    vista::backend::tune_allocator();
    let cfg = VistaConfig::default();
    let device = Device::flex();
    let model = cfg.init(&device);
    let [h, w] = cfg.image_size;
    let img = || {
        Tensor::<4>::from_data(
            TensorData::new(vec![0.1f32; 3 * h * w], [1, 3, h, w]),
            &device,
        )
    };
    let _ = model.encode_frames(img(), 1.0).tokens.into_data();
    let t = Instant::now();
    for _ in 0..30 {
        let f = model.encode_frames(img(), 1.0);
        let _ = f.tokens.clone().into_data();
    }
    println!("one thread {:.3}", t.elapsed().as_secs_f64() / 30.0);
}
