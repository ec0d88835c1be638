//! The shared preprocessing against transformers' DINOv3 image processor (rescale, float
//! antialiased bilinear resize, ImageNet normalization) on a committed image.

use crate::common::*;
use vista::preprocess::preprocess_image;

#[test]
fn matches_hugging_face_processor_within_2e3() {
    let img = image::open(fixture("dinov3/preprocess/input.png")).unwrap();
    let want = load_fixture("dinov3/preprocess/expected.safetensors");
    for (key, h, w) in [
        ("pixel_values_192x192", 192, 192),
        ("pixel_values_112x160", 112, 160),
    ] {
        let got = preprocess_image(&img, h, w);
        assert_eq!(want[key].shape, vec![3, h, w]);
        let d = max_abs_diff(&got, &want[key].data);
        println!("{key}: max abs diff {d:e}");
        assert!(d <= 2e-3, "{key}: {d}");
    }
}
