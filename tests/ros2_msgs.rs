//! The ROS 2 messages against an outside implementation: `tools/make_ros2_fixtures.py` wrote
//! each case with the `rosbags` CDR serializers (`tests/fixtures/ros2/<case>.cdr`) and the values
//! `rosbags` reads back (`messages.json`). Both directions must be byte-exact: our encoding of
//! those values is rosbags' bytes, and our decoding of rosbags' bytes is those values (and
//! re-encodes to the same bytes). Big-endian copies decode to the same values, and the RIHS01
//! type hashes are rosbags'.

use crate::common;

use serde_json::Value;
use vista::ros2::{
    Bool, CompressedImage, Float32MultiArray, Header, Image, Message, MultiArrayDimension,
    Odometry, Quaternion, Time, Twist, Vector3,
};

fn fixtures() -> Value {
    let text = std::fs::read_to_string(common::fixture("ros2/messages.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn cdr(name: &str) -> Vec<u8> {
    std::fs::read(common::fixture(&format!("ros2/{name}.cdr"))).unwrap()
}

/// Floats are decimal strings in the fixture: `str::parse` rounds correctly, serde_json's
/// default parser does not always.
fn f64_(v: &Value) -> f64 {
    v.as_str().unwrap().parse().unwrap()
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array().unwrap().iter().map(f64_).collect()
}

fn u8s(v: &Value) -> Vec<u8> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| u8::try_from(x.as_u64().unwrap()).unwrap())
        .collect()
}

fn u32_(v: &Value) -> u32 {
    u32::try_from(v.as_u64().unwrap()).unwrap()
}

fn str_(v: &Value) -> String {
    v.as_str().unwrap().to_owned()
}

fn header(v: &Value) -> Header {
    Header {
        stamp: Time {
            sec: i32::try_from(v["stamp"]["sec"].as_i64().unwrap()).unwrap(),
            nanosec: u32_(&v["stamp"]["nanosec"]),
        },
        frame_id: str_(&v["frame_id"]),
    }
}

fn vec3(v: &Value) -> Vector3 {
    Vector3 {
        x: f64_(&v["x"]),
        y: f64_(&v["y"]),
        z: f64_(&v["z"]),
    }
}

fn twist(v: &Value) -> Twist {
    Twist {
        linear: vec3(&v["linear"]),
        angular: vec3(&v["angular"]),
    }
}

fn cov(v: &Value) -> [f64; 36] {
    f64s(v).try_into().unwrap()
}

/// Builds the case's message from its JSON values, encodes it, and checks it against the
/// fixture bytes in both directions; also decodes the big-endian copy when there is one.
fn check<M: Message + PartialEq + std::fmt::Debug>(name: &str, msg: M, big_endian: bool) {
    let bytes = cdr(name);
    assert_eq!(
        msg.encode().unwrap(),
        bytes,
        "{name}: our encoding differs from rosbags'"
    );
    let decoded = M::decode(&bytes).unwrap_or_else(|e| panic!("{name}: {e}"));
    assert_eq!(decoded, msg, "{name}: decoded values");
    assert_eq!(decoded.encode().unwrap(), bytes, "{name}: re-encoding");
    if big_endian {
        let be = cdr(&format!("{name}.be"));
        assert_eq!(&be[..2], &[0, 0], "{name}.be: not big-endian");
        assert_eq!(M::decode(&be).unwrap(), msg, "{name}.be: decoded values");
    }
    // Every truncation fails with an error naming the type, never a panic.
    for n in 0..bytes.len() {
        let e = M::decode(&bytes[..n]).expect_err(&format!("{name} cut at {n} bytes decoded"));
        assert_eq!(e.type_name, M::TYPE);
    }
    // Any single corrupted byte decodes or fails cleanly.
    for i in 4..bytes.len() {
        let mut b = bytes.clone();
        b[i] ^= 0xa5;
        let _ = M::decode(&b);
    }
}

fn check_case(name: &str, typ: &str, v: &Value, be: bool) {
    match typ {
        "sensor_msgs/msg/Image" => check(
            name,
            Image {
                header: header(&v["header"]),
                height: u32_(&v["height"]),
                width: u32_(&v["width"]),
                encoding: str_(&v["encoding"]),
                is_bigendian: u8::try_from(v["is_bigendian"].as_u64().unwrap()).unwrap(),
                step: u32_(&v["step"]),
                data: u8s(&v["data"]),
            },
            be,
        ),
        "sensor_msgs/msg/CompressedImage" => check(
            name,
            CompressedImage {
                header: header(&v["header"]),
                format: str_(&v["format"]),
                data: u8s(&v["data"]),
            },
            be,
        ),
        "nav_msgs/msg/Odometry" => {
            let p = &v["pose"]["pose"];
            let q = &p["orientation"];
            check(
                name,
                Odometry {
                    header: header(&v["header"]),
                    child_frame_id: str_(&v["child_frame_id"]),
                    position: vec3(&p["position"]),
                    orientation: Quaternion {
                        x: f64_(&q["x"]),
                        y: f64_(&q["y"]),
                        z: f64_(&q["z"]),
                        w: f64_(&q["w"]),
                    },
                    pose_covariance: cov(&v["pose"]["covariance"]),
                    twist: twist(&v["twist"]["twist"]),
                    twist_covariance: cov(&v["twist"]["covariance"]),
                },
                be,
            )
        }
        "std_msgs/msg/Bool" => check(
            name,
            Bool {
                data: v["data"].as_bool().unwrap(),
            },
            be,
        ),
        "std_msgs/msg/Float32MultiArray" => check(
            name,
            Float32MultiArray {
                dim: v["layout"]["dim"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|d| MultiArrayDimension {
                        label: str_(&d["label"]),
                        size: u32_(&d["size"]),
                        stride: u32_(&d["stride"]),
                    })
                    .collect(),
                data_offset: u32_(&v["layout"]["data_offset"]),
                // rosbags reads float32 into Python floats: exact, so the cast back is too.
                data: f64s(&v["data"]).into_iter().map(|x| x as f32).collect(),
            },
            be,
        ),
        "geometry_msgs/msg/Twist" => check(name, twist(v), be),
        other => panic!("{name}: no test for type {other}"),
    }
}

#[test]
fn rosbags_encodings_round_trip_byte_exact() {
    let f = fixtures();
    let cases = f["cases"].as_object().unwrap();
    let be: Vec<&str> = f["big_endian"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert!(cases.len() >= 11, "{} cases", cases.len());
    for (name, case) in cases {
        check_case(
            name,
            case["type"].as_str().unwrap(),
            &case["value"],
            be.contains(&name.as_str()),
        );
    }
    // Every type the node exchanges has a case.
    let typed: Vec<&str> = cases
        .values()
        .map(|c| c["type"].as_str().unwrap())
        .collect();
    for t in [
        Image::TYPE,
        CompressedImage::TYPE,
        Odometry::TYPE,
        Bool::TYPE,
        Float32MultiArray::TYPE,
        Twist::TYPE,
    ] {
        assert!(typed.contains(&t), "no fixture of {t}");
    }
}

#[test]
fn type_hashes_are_rosbags_rihs01() {
    let f = fixtures();
    let hashes = f["type_hashes"].as_object().unwrap();
    let ours = [
        (Image::TYPE, Image::TYPE_HASH),
        (CompressedImage::TYPE, CompressedImage::TYPE_HASH),
        (Odometry::TYPE, Odometry::TYPE_HASH),
        (Bool::TYPE, Bool::TYPE_HASH),
        (Float32MultiArray::TYPE, Float32MultiArray::TYPE_HASH),
        (Twist::TYPE, Twist::TYPE_HASH),
    ];
    assert_eq!(hashes.len(), ours.len());
    for (t, h) in ours {
        assert_eq!(hashes[t].as_str(), Some(h), "{t}");
    }
}

#[test]
fn dds_type_names_follow_the_ros2_convention() {
    // package/msg/Type → package::msg::dds_::Type_
    for (t, dds) in [
        (Image::TYPE, Image::DDS_TYPE),
        (CompressedImage::TYPE, CompressedImage::DDS_TYPE),
        (Odometry::TYPE, Odometry::DDS_TYPE),
        (Bool::TYPE, Bool::DDS_TYPE),
        (Float32MultiArray::TYPE, Float32MultiArray::DDS_TYPE),
        (Twist::TYPE, Twist::DDS_TYPE),
    ] {
        let (pkg, name) = t.split_once("/msg/").unwrap();
        assert_eq!(dds, format!("{pkg}::msg::dds_::{name}_"));
    }
}

#[test]
fn odometry_fixture_reads_as_a_planar_pose() {
    let odom = Odometry::decode(&cdr("odometry")).unwrap();
    assert_eq!((odom.position.x, odom.position.y), (1.5, -2.25));
    assert!((odom.orientation.yaw() - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
    assert_eq!(odom.header.stamp.as_nanos(), 1_700_000_002_250_000_000);
    assert_eq!(odom.header.frame_id, "odom");
    assert_eq!(odom.child_frame_id, "base");
}

// ---- the messages in the project's terms (vista::ros2::robot) ----

use vista::nav::Velocity;
use vista::ros2::robot;

#[test]
fn raw_images_decode_by_encoding_and_step() {
    let rgb = robot::image_rgb(&Image::decode(&cdr("image_rgb8")).unwrap()).unwrap();
    assert_eq!(rgb.dimensions(), (4, 3));
    // data[i] = 7·i; pixel (1, 2) starts at byte 2·12 + 1·3 = 27.
    assert_eq!(rgb.get_pixel(1, 2).0, [189, 196, 203]);
    // bgr8, 3 wide with rows of 11 bytes (2 of padding), data[i] = 21 − i: pixel (2, 1)
    // starts at byte 11 + 6 = 17, stored [4, 3, 2] as b, g, r.
    let bgr = Image::decode(&cdr("image_bgr8_padded_rows")).unwrap();
    let img = robot::image_rgb(&bgr).unwrap();
    assert_eq!(img.dimensions(), (3, 2));
    assert_eq!(img.get_pixel(2, 1).0, [2, 3, 4]);
    assert_eq!(img.get_pixel(0, 0).0, [19, 20, 21]);

    let mut short = bgr.clone();
    short.data.pop();
    let e = robot::image_rgb(&short).unwrap_err();
    assert!(e.contains("`data` has 21 bytes"), "{e}");
    let depth = Image {
        encoding: "16UC1".into(),
        ..bgr.clone()
    };
    let e = robot::image_rgb(&depth).unwrap_err();
    assert!(e.contains("`encoding` \"16UC1\""), "{e}");
    let empty = Image { width: 0, ..bgr };
    assert!(robot::image_rgb(&empty).unwrap_err().contains("empty"));
}

#[test]
fn compressed_images_decode_and_broken_ones_are_refused() {
    let jpeg = CompressedImage::decode(&cdr("compressed_jpeg")).unwrap();
    assert_eq!(robot::compressed_rgb(&jpeg).unwrap().dimensions(), (8, 6));
    // Three bytes of a JPEG header are not an image.
    let cut = CompressedImage::decode(&cdr("compressed_empty_frame_id")).unwrap();
    let e = robot::compressed_rgb(&cut).unwrap_err();
    assert!(e.starts_with("`data` (3 bytes)"), "{e}");
}

#[test]
fn odometry_to_pose_refuses_degenerate_values() {
    let odom = Odometry::decode(&cdr("odometry")).unwrap();
    let pose = robot::odometry_pose(&odom).unwrap();
    assert_eq!((pose.x, pose.y), (1.5, -2.25));
    assert!((pose.yaw - std::f32::consts::FRAC_PI_4).abs() < 1e-6);
    let zeroed = Odometry {
        orientation: Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 0.0,
        },
        ..odom.clone()
    };
    let e = robot::odometry_pose(&zeroed).unwrap_err();
    assert!(e.contains("`pose.pose.orientation`"), "{e}");
    let mut nan = odom;
    nan.position.y = f64::NAN;
    assert!(robot::odometry_pose(&nan)
        .unwrap_err()
        .contains("`pose.pose.position`"));
}

#[test]
fn published_messages_are_the_reference_bytes() {
    assert_eq!(robot::stop().encode().unwrap(), cdr("twist_zero"));
    assert_eq!(
        robot::reached_goal(true).encode().unwrap(),
        cdr("bool_true")
    );
    assert_eq!(
        robot::reached_goal(false).encode().unwrap(),
        cdr("bool_false")
    );
    // The waypoint case holds these f32 values exactly.
    let w = robot::waypoint([0.1, -0.05, 0.99875, -0.0499792]);
    assert_eq!(w.encode().unwrap(), cdr("waypoint"));
    let t = robot::twist(Velocity {
        v: 0.25,
        omega: -0.5,
    });
    assert_eq!((t.linear.x, t.angular.z), (0.25, -0.5));
    assert_eq!(
        (t.linear.y, t.linear.z, t.angular.x, t.angular.y),
        (0.0, 0.0, 0.0, 0.0)
    );
}
