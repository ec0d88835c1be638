pub mod dinov3;
