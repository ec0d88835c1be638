//! VISTA: DINOv3 encoder + projector over k observation frames and the goal, action-history
//! tokens, a transformer decoder, and distance / action readouts (paper §3–4).

use anyhow::Context;
use burn::module::Module;
use burn::nn::{Embedding, EmbeddingConfig, Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use super::action_history::ActionHistory;
use super::decoder::{Decoder, DecoderConfig, Int8Decoder};
use super::dinov3::{Dinov3, Dinov3Config};
use super::goal_fusion::{self, GoalFusion};
use super::pixel_scan::{self, PixelFusion};
use super::projector::Projector;

/// The input of each action-history token.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HistoryInput {
    /// The paper's `[dx/φ, dy/φ, cos Δψ, sin Δψ]`.
    #[default]
    Displacement,
    /// Only the normalized step length, as `[‖(dx, dy)‖/φ, 0, 1, 0]`: the scale reference VISTA
    /// needs, without the path's shape. Trained on smooth drives, a model given the shape
    /// learns to continue its own past motion (the copycat shortcut of behaviour cloning): in
    /// closed loop a small drift then feeds on itself, and on a straight history it does not
    /// turn (README, "Closed-loop benchmark").
    StepLength,
}

/// Where the waypoints are read from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionReadout {
    /// The paper's: the decoder's action readout token.
    #[default]
    Decoder,
    /// Only the goal comparison ([`VistaConfig::goal_fusion`]'s vector) and, with history, the
    /// mean history token, concatenated: the waypoints cannot see the current view except
    /// through its comparison with the goal. Why: on route drives the current view alone
    /// predicts the way, and the sim VISTAs' waypoints followed the goal ever less the longer
    /// they trained; a comparison of two views is the same function in every world. Not in
    /// the paper.
    GoalFusion,
}

/// Every size of the model. Defaults are the paper's "Model configuration" table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VistaConfig {
    pub encoder: Dinov3Config,
    /// (height, width) of every input image; multiples of 2·patch size.
    pub image_size: [usize; 2],
    pub d_model: usize,
    pub num_heads: usize,
    pub num_layers: usize,
    pub ff_mult: usize,
    pub dropout: f64,
    pub action_hidden: usize,
    pub head_hidden: usize,
    /// k: observation frames (oldest first); k − 1 history tokens.
    pub context: usize,
    /// ℓ: predicted waypoints.
    pub horizon: usize,
    /// false = "VISTA w/o AH": no history tokens at all.
    pub use_action_history: bool,
    /// What each history token is made from (see [`HistoryInput`]); the paper's displacement
    /// by default.
    pub history_input: HistoryInput,
    /// Waypoints carry (cos, sin) of the heading besides (x, y).
    pub learn_angle: bool,
    pub decoder_rope_base: f64,
    /// false: the decoder sees only the current observation's and the goal's image tokens, not
    /// the k − 1 earlier frames' (the history tokens stay). Earlier frames show the robot's
    /// own recent motion, which on recorded drives predicts the next motion (the copycat
    /// shortcut of behaviour cloning from observation histories); this tests that. The sim
    /// VISTA trained without them drove worse (README "Closed-loop benchmark").
    pub context_images: bool,
    /// An auxiliary head on the action readout token that predicts the goal's bearing (unit
    /// vector of its position in the current frame), trained by `loss.goal_weight`. A route
    /// drive passes each place once, so the current image alone predicts the waypoints and
    /// the action loss gives no reason to look at the goal; this head asks the action token
    /// to carry where the goal lies. Deployment ignores its output.
    pub goal_head: bool,
    /// true: the decoder also gets the goal's image tokens minus the current frame's, grid
    /// cell by grid cell, as one more frame of tokens (with its own learned embedding, starting
    /// at zero). With frozen stand-in features, the sim VISTA's decoder did not learn to compare
    /// the two images in its budget (the goal-bearing loss stayed at the image-only baseline);
    /// a per-cell difference makes "the goal is nearer, or turned" a linear read-out. The
    /// paper's DINOv3 VISTA has no such tokens.
    pub goal_difference: bool,
    /// true: a [`GoalFusion`] vector, made from learned 1-D scans of the current frame and
    /// the goal and their correlation at each sideways shift, is added to both readout
    /// tokens. With the oracle's distances the sim VISTA's own waypoints still collided in
    /// every rooms trial: the decoder did not learn to find where the goal view lies in the
    /// current one. Not in the paper.
    pub goal_fusion: bool,
    /// [`VistaConfig::goal_fusion`]'s widest sideways shift, in scan columns (16 over the
    /// image's width).
    pub goal_fusion_max_shift: usize,
    /// Goal masking (NoMaD's): in training, this share of the samples sees a learned mask
    /// token in place of the goal's tokens, their distance and bearing losses left out, so
    /// the same weights also predict the goal-free waypoints. At deployment the difference
    /// between the goal's waypoints and the goal-free ones is the part of the answer the goal
    /// caused, which classifier-free guidance scales (`nav.guidance`): the sim VISTAs'
    /// waypoints reacted to the goal's bearing 3–7× more weakly than the route. 0 (the
    /// default): no mask token.
    pub goal_mask_prob: f64,
    /// What the action head reads (see [`ActionReadout`]); the decoder by default.
    pub action_readout: ActionReadout,
    /// true: every frame also carries its raw colour profile across the columns (extra
    /// tokens that the decoder never sees), and the current frame's is compared with the
    /// goal's at each sideways shift and zoom ([`pixel_scan`]); an MLP of those comparisons
    /// is added to the goal comparison (to both readout tokens, and to what
    /// [`ActionReadout::GoalFusion`] reads). The learned comparison told the bearing too
    /// coarsely for the waypoints to turn. Not in the paper.
    pub pixel_scan: bool,
}

impl Default for VistaConfig {
    fn default() -> Self {
        Self {
            encoder: Dinov3Config::default(),
            image_size: [192, 192],
            d_model: 512,
            num_heads: 8,
            num_layers: 6,
            ff_mult: 4,
            // The authors' decoder (a RoFormer from a module their public repository does not
            // contain) cannot be read; ViNT's, `nn.TransformerEncoderLayer`, defaults to 0.1
            // on the attention weights, after attention, inside and after the feed-forward.
            dropout: 0.1,
            action_hidden: 256,
            head_hidden: 256,
            context: 5,
            horizon: 5,
            use_action_history: true,
            history_input: HistoryInput::Displacement,
            learn_angle: true,
            decoder_rope_base: 100.0,
            context_images: true,
            goal_head: false,
            goal_difference: false,
            goal_fusion: false,
            goal_fusion_max_shift: 5,
            goal_mask_prob: 0.0,
            action_readout: ActionReadout::Decoder,
            pixel_scan: false,
        }
    }
}

impl VistaConfig {
    /// A tiny model of the same shape (1-layer encoder and decoder, width 32) on
    /// `image`×`image` frames: for tests and examples that need a real, fast VISTA.
    pub fn tiny(image: usize) -> Self {
        Self {
            encoder: Dinov3Config {
                hidden_size: 32,
                num_hidden_layers: 1,
                num_attention_heads: 2,
                intermediate_size: 64,
                ..Default::default()
            },
            image_size: [image, image],
            d_model: 32,
            num_heads: 2,
            num_layers: 1,
            action_hidden: 16,
            head_hidden: 16,
            ..Default::default()
        }
    }

    /// Values per waypoint: 4 with the heading, 2 without.
    pub fn action_dim(&self) -> usize {
        if self.learn_angle {
            4
        } else {
            2
        }
    }

    /// The action head's input width: d, or with [`ActionReadout::GoalFusion`] d per part.
    pub fn action_head_inputs(&self) -> usize {
        match self.action_readout {
            ActionReadout::Decoder => self.d_model,
            ActionReadout::GoalFusion => self.d_model * (1 + self.use_action_history as usize),
        }
    }

    /// Image tokens per frame after the projector.
    pub fn token_grid(&self) -> (usize, usize) {
        let p = self.encoder.patch_size;
        (self.image_size[0] / p / 2, self.image_size[1] / p / 2)
    }

    pub fn validate(&self) -> Result<(), String> {
        let p = 2 * self.encoder.patch_size;
        if !self.image_size[0].is_multiple_of(p) || !self.image_size[1].is_multiple_of(p) {
            return Err(format!(
                "image_size {:?} must be multiples of {p} (2 × patch size, for pixel unshuffle)",
                self.image_size
            ));
        }
        if !self.d_model.is_multiple_of(self.num_heads)
            || !(self.d_model / self.num_heads).is_multiple_of(4)
        {
            return Err(format!(
                "d_model {} / num_heads {} must give a head dim divisible by 4 (2D RoPE)",
                self.d_model, self.num_heads
            ));
        }
        if self.context < 1 || self.horizon < 1 {
            return Err("context and horizon must be ≥ 1".into());
        }
        if !(0.0..1.0).contains(&self.goal_mask_prob) {
            return Err(format!(
                "goal_mask_prob {} must be in [0, 1): some samples must show their goal",
                self.goal_mask_prob
            ));
        }
        if self.action_readout == ActionReadout::GoalFusion && !self.goal_fusion && !self.pixel_scan
        {
            return Err(
                "action_readout = \"goal_fusion\" needs goal_fusion or pixel_scan = true".into(),
            );
        }
        if self.pixel_scan
            && (!self.image_size[1].is_multiple_of(pixel_scan::COLUMNS)
                || !self.image_size[0].is_multiple_of(2))
        {
            return Err(format!(
                "pixel_scan needs an image width that is a multiple of {} and an even height, \
                 got {:?}",
                pixel_scan::COLUMNS,
                self.image_size
            ));
        }
        if self.goal_fusion_max_shift >= goal_fusion::COLUMNS {
            return Err(format!(
                "goal_fusion_max_shift {} must be below the scan's {} columns",
                self.goal_fusion_max_shift,
                goal_fusion::COLUMNS
            ));
        }
        Ok(())
    }

    /// The config fields that the weights' shapes contradict, as "field: config X, tensors Y".
    /// Shapes cannot show a head count or a RoPE base: those rely on the writer recording the
    /// config of the module it trained (the trainer does, `--init-encoder` included).
    pub fn disagreements(&self, tensors: &super::weights::TensorMap) -> Vec<String> {
        let dim = |name: &str, i: usize| tensors.get(name).and_then(|t| t.shape.get(i).copied());
        let layers = |prefix: &str| {
            tensors
                .keys()
                .filter_map(|k| {
                    k.strip_prefix(prefix)?
                        .split('.')
                        .next()?
                        .parse::<usize>()
                        .ok()
                })
                .max()
                .map(|n| n + 1)
        };
        let e = &self.encoder;
        let d = self.d_model;
        let checks: [(&str, usize, Option<usize>); 17] = [
            (
                "encoder.hidden_size",
                e.hidden_size,
                dim("encoder.embeddings.cls_token", 2),
            ),
            (
                "encoder.num_register_tokens",
                e.num_register_tokens,
                dim("encoder.embeddings.register_tokens", 1),
            ),
            (
                "encoder.patch_size",
                e.patch_size,
                dim("encoder.embeddings.patch_embeddings.weight", 2),
            ),
            (
                "encoder.num_hidden_layers",
                e.num_hidden_layers,
                layers("encoder.layer."),
            ),
            (
                "encoder.intermediate_size",
                e.intermediate_size,
                dim("encoder.layer.0.mlp.up_proj.weight", 0),
            ),
            ("d_model", d, dim("decoder.temporal_embedding.weight", 1)),
            (
                "context",
                self.context,
                dim("decoder.temporal_embedding.weight", 0).map(|f| f.saturating_sub(1)),
            ),
            ("num_layers", self.num_layers, layers("decoder.layers.")),
            (
                "ff_mult",
                self.ff_mult,
                dim("decoder.layers.0.mlp.fc1.weight", 0).map(|f| f / d.max(1)),
            ),
            (
                "head_hidden",
                self.head_hidden,
                dim("distance_head.fc1.weight", 0),
            ),
            (
                "horizon",
                self.horizon,
                dim("action_head.fc2.weight", 0).map(|n| n / self.action_dim()),
            ),
            (
                "use_action_history",
                self.use_action_history as usize,
                Some(tensors.contains_key("action_history.fc1.weight") as usize),
            ),
            (
                "goal_head",
                self.goal_head as usize,
                Some(tensors.contains_key("goal_head.fc1.weight") as usize),
            ),
            (
                "goal_difference",
                self.goal_difference as usize,
                Some(tensors.contains_key("goal_difference.weight") as usize),
            ),
            (
                "goal_fusion",
                self.goal_fusion as usize,
                Some(tensors.contains_key("goal_fusion.scan.weight") as usize),
            ),
            (
                "pixel_scan",
                self.pixel_scan as usize,
                Some(tensors.contains_key("pixel_fusion.fc1.weight") as usize),
            ),
            (
                "goal_mask_prob > 0",
                (self.goal_mask_prob > 0.0) as usize,
                Some(tensors.contains_key("goal_mask.weight") as usize),
            ),
        ];
        let mut out: Vec<String> = checks
            .iter()
            .filter_map(|(field, cfg, got)| match got {
                Some(g) if g != cfg => Some(format!("{field}: config {cfg}, tensors {g}")),
                _ => None,
            })
            .collect();
        if self.goal_fusion {
            if let Some(n) = dim("goal_fusion.fc1.weight", 1) {
                let got = goal_fusion::max_shift_of(n);
                if got != Some(self.goal_fusion_max_shift) {
                    out.push(format!(
                        "goal_fusion_max_shift: config {}, tensors {}",
                        self.goal_fusion_max_shift,
                        got.map_or(format!("none ({n} inputs)"), |s| s.to_string())
                    ));
                }
            }
        }
        if let Some(n) = dim("action_head.fc1.weight", 1) {
            if n != self.action_head_inputs() {
                out.push(format!(
                    "action_readout {:?} (with use_action_history {}): action head inputs: \
                     config {}, tensors {n}",
                    self.action_readout,
                    self.use_action_history,
                    self.action_head_inputs()
                ));
            }
        }
        if self.use_action_history {
            if let Some(h) = dim("action_history.fc1.weight", 0) {
                if h != self.action_hidden {
                    out.push(format!(
                        "action_hidden: config {}, tensors {h}",
                        self.action_hidden
                    ));
                }
            }
        }
        out
    }

    pub fn init(&self, device: &Device) -> Vista {
        self.validate().expect("valid VistaConfig");
        let d = self.d_model;
        let head_of = |inputs: usize, out: usize| Head {
            fc1: LinearConfig::new(inputs, self.head_hidden).init(device),
            fc2: LinearConfig::new(self.head_hidden, out).init(device),
        };
        let head = |out: usize| head_of(d, out);
        Vista {
            encoder: self.encoder.init(device),
            projector: Projector::new(self.encoder.hidden_size, d, device),
            action_history: self
                .use_action_history
                .then(|| ActionHistory::new(4, self.action_hidden, d, device)),
            decoder: DecoderConfig {
                frames: self.context + 1,
                d_model: d,
                num_heads: self.num_heads,
                num_layers: self.num_layers,
                ff_mult: self.ff_mult,
                dropout: self.dropout,
                rope_base: self.decoder_rope_base,
            }
            .init(device),
            readout: EmbeddingConfig::new(2, d).init(device),
            distance_head: head(1),
            action_head: head_of(self.action_head_inputs(), self.horizon * self.action_dim()),
            goal_head: self.goal_head.then(|| head(2)),
            goal_difference: self.goal_difference.then(|| {
                EmbeddingConfig::new(1, d)
                    .with_initializer(burn::nn::Initializer::Zeros)
                    .init(device)
            }),
            goal_fusion: self.goal_fusion.then(|| {
                let (h, w) = self.token_grid();
                GoalFusion::new(h * w, d, self.goal_fusion_max_shift, device)
            }),
            goal_mask: (self.goal_mask_prob > 0.0).then(|| EmbeddingConfig::new(1, d).init(device)),
            pixel_fusion: self.pixel_scan.then(|| PixelFusion::new(d, device)),
            context: self.context,
            horizon: self.horizon,
            action_dim: self.action_dim(),
            step_length_history: self.history_input == HistoryInput::StepLength,
            context_images: self.context_images,
            action_from_fusion: self.action_readout == ActionReadout::GoalFusion,
        }
    }
}

/// `[B, n, 4]` displacements → `[B, n, 4]` rows `[‖(dx, dy)‖, 0, 1, 0]` ([`HistoryInput::StepLength`]).
fn step_lengths(history: Tensor<3>) -> Tensor<3> {
    let [b, n, _] = history.dims();
    let len = history
        .slice([0..b, 0..n, 0..2])
        .powi_scalar(2)
        .sum_dim(2)
        .sqrt();
    let zero = len.zeros_like();
    Tensor::cat(vec![len.clone(), zero.clone(), len.ones_like(), zero], 2)
}

/// MLP [hidden] (ReLU) → out.
#[derive(Module, Debug)]
pub struct Head {
    pub fc1: Linear,
    pub fc2: Linear,
}

impl Head {
    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        self.fc2.forward(relu(self.fc1.forward(x)))
    }
}

#[derive(Module, Debug)]
pub struct Vista {
    pub encoder: Dinov3,
    pub projector: Projector,
    pub action_history: Option<ActionHistory>,
    pub decoder: Decoder,
    /// Row 0: the distance readout token; row 1: the action readout token.
    pub readout: Embedding,
    pub distance_head: Head,
    pub action_head: Head,
    /// [`VistaConfig::goal_head`].
    pub goal_head: Option<Head>,
    /// [`VistaConfig::goal_difference`]: the difference tokens' embedding `[1, d]`.
    pub goal_difference: Option<Embedding>,
    /// [`VistaConfig::goal_fusion`].
    pub goal_fusion: Option<GoalFusion>,
    /// [`VistaConfig::goal_mask_prob`]: the mask token `[1, d]` shown in place of a goal.
    pub goal_mask: Option<Embedding>,
    /// [`VistaConfig::pixel_scan`].
    pub pixel_fusion: Option<PixelFusion>,
    context: usize,
    horizon: usize,
    action_dim: usize,
    /// [`HistoryInput::StepLength`].
    step_length_history: bool,
    /// [`VistaConfig::context_images`].
    context_images: bool,
    /// [`VistaConfig::action_readout`] is [`ActionReadout::GoalFusion`].
    action_from_fusion: bool,
}

/// Encoded frames: `[N, T, d]` tokens on a `grid`, the unit the navigation cache stores.
#[derive(Debug, Clone)]
pub struct FrameTokens {
    pub tokens: Tensor<3>,
    pub grid: (usize, usize),
}

#[derive(Debug, Clone)]
pub struct VistaOutput {
    /// Normalized metric distance to the goal `[B]`.
    pub distance: Tensor<1>,
    /// `[B, ℓ, 4]` (x/φ, y/φ cumulative, unit (cos, sin)) or `[B, ℓ, 2]` without angles.
    pub action: Tensor<3>,
    /// `[B, 2]`: the goal's predicted bearing (cos, sin), with [`VistaConfig::goal_head`].
    pub goal: Option<Tensor<2>>,
}

/// One row of [`VistaOutput`] on the host: (distance, waypoints `[x, y, cos, sin]`).
pub type RowOutput = (f32, Vec<[f32; 4]>);

impl VistaOutput {
    /// Per row: the predicted distance and ℓ waypoints `[x, y, cos, sin]` on the host. Models
    /// without angles get (cos, sin) = (1, 0), "no heading change".
    pub fn to_rows(&self) -> Result<Vec<RowOutput>, String> {
        let [b, l, a] = self.action.dims();
        let read = |t: burn::tensor::TensorData| {
            t.try_into_vec_as::<f32>()
                .map_err(|e| format!("reading model output: {e:?}"))
        };
        let dist = read(self.distance.to_data())?;
        let act = read(self.action.to_data())?;
        Ok((0..b)
            .map(|r| {
                let wps = (0..l)
                    .map(|j| {
                        let v = &act[(r * l + j) * a..(r * l + j + 1) * a];
                        if a >= 4 {
                            [v[0], v[1], v[2], v[3]]
                        } else {
                            [v[0], v[1], 1.0, 0.0]
                        }
                    })
                    .collect();
                (dist[r], wps)
            })
            .collect())
    }
}

impl Vista {
    /// Encoder + projector for a batch of images `[N, 3, H, W]`; `coord_scale` is the encoder's
    /// train-time RoPE augmentation (1.0 in eval).
    pub fn encode_frames(&self, images: Tensor<4>, coord_scale: f64) -> FrameTokens {
        self.encode_frames_with(images, coord_scale, None)
    }

    /// [`Self::encode_frames`]; with `frozen = Some(f)` the encoder's embeddings and first `f`
    /// layers run on the inner (non-autodiff) backend, their tokens re-entering the graph as
    /// constants: a frozen part records no graph and gets no backward pass. `f` at or above
    /// the encoder's depth freezes all of it, the final norm included; None trains all of it.
    pub fn encode_frames_with(
        &self,
        images: Tensor<4>,
        coord_scale: f64,
        frozen: Option<usize>,
    ) -> FrameTokens {
        let depth = self.encoder.layer.len();
        let pixels = self.pixel_fusion.is_some().then(|| images.clone());
        let (patches, enc_grid) = match frozen.filter(|_| images.is_autodiff()) {
            None => {
                let enc = self.encoder.forward_with(images, coord_scale, None);
                (enc.patch_tokens(), enc.grid)
            }
            Some(f) if f >= depth => {
                let enc = self
                    .encoder
                    .valid()
                    .forward_with(images.inner(), coord_scale, None);
                (enc.patch_tokens().autodiff(), enc.grid)
            }
            Some(f) => {
                let (x, grid) = self
                    .encoder
                    .valid()
                    .hidden_before(images.inner(), coord_scale, f);
                let enc = self
                    .encoder
                    .forward_from(x.autodiff(), grid, coord_scale, f);
                (enc.patch_tokens(), enc.grid)
            }
        };
        let frames = self.project(patches, enc_grid);
        match pixels {
            Some(images) => self.with_pixel_scan(frames, images),
            None => frames,
        }
    }

    /// With [`VistaConfig::pixel_scan`], `frames` `[N, T, d]` of `images` `[N, 3, H, W]` get
    /// each image's profile appended as [`pixel_scan::tokens_for`] tokens; else unchanged.
    /// Every path that makes frame tokens from pixels calls this, so the caches hold them.
    pub fn with_pixel_scan(&self, frames: FrameTokens, images: Tensor<4>) -> FrameTokens {
        if self.pixel_fusion.is_none() {
            return frames;
        }
        let [_, _, d] = frames.tokens.dims();
        let profile = pixel_scan::profile_tokens(images, d);
        FrameTokens {
            tokens: Tensor::cat(vec![frames.tokens, profile], 1),
            grid: frames.grid,
        }
    }

    /// Each sample's k observations and goal (`[B, k, 3, H, W]`, `[B, 3, H, W]`) encoded as
    /// `[B, k + 1, T, d]` (goal last, what [`Self::decode`] takes), and the token grid;
    /// `frozen` as in [`Self::encode_frames_with`].
    pub fn encode_samples(
        &self,
        obs: Tensor<5>,
        goal: Tensor<4>,
        coord_scale: f64,
        frozen: Option<usize>,
    ) -> (Tensor<4>, (usize, usize)) {
        let [b, k, c, h, w] = obs.dims();
        let images =
            Tensor::cat(vec![obs, goal.unsqueeze_dim(1)], 1).reshape([b * (k + 1), c, h, w]);
        let frames = self.encode_frames_with(images, coord_scale, frozen);
        let [_, t, d] = frames.tokens.dims();
        (frames.tokens.reshape([b, k + 1, t, d]), frames.grid)
    }

    /// [`Self::encode_frames`] at RoPE scale 1 (evaluation) with the images split over up to
    /// `shards` threads, as [`sharded`] does for whole rows.
    pub fn encode_frames_sharded(&self, images: Tensor<4>, shards: usize) -> FrameTokens {
        use rayon::prelude::*;
        let [n, c, h, w] = images.dims();
        let ranges = row_shards(n, shards);
        if ranges.len() == 1 {
            // One image (the navigation step's new frame): split each layer instead.
            let enc = self.encoder.forward_sharded(images.clone(), shards);
            return self.with_pixel_scan(self.project(enc.patch_tokens(), enc.grid), images);
        }
        let parts: Vec<FrameTokens> = ranges
            .into_par_iter()
            .map(|r| self.encode_frames(images.clone().slice([r, 0..c, 0..h, 0..w]), 1.0))
            .collect();
        let grid = parts[0].grid;
        FrameTokens {
            tokens: Tensor::cat(parts.into_iter().map(|p| p.tokens).collect(), 0),
            grid,
        }
    }

    /// The projector over encoder patch tokens `[N, h·w, C]` on the encoder grid `enc_grid`.
    pub fn project(&self, patches: Tensor<3>, enc_grid: (usize, usize)) -> FrameTokens {
        let grid = (enc_grid.0 / 2, enc_grid.1 / 2);
        let tokens = self.projector.forward(patches, enc_grid);
        FrameTokens { tokens, grid }
    }

    /// The full model on `[B, k, 3, H, W]` observations (oldest first), `[B, 3, H, W]` goals and
    /// `[B, k−1, 4]` history (ignored without the history MLP).
    pub fn forward(
        &self,
        obs: Tensor<5>,
        goal: Tensor<4>,
        history: Option<Tensor<3>>,
        coord_scale: f64,
    ) -> VistaOutput {
        self.forward_with(obs, goal, history, coord_scale, None)
    }

    /// [`Self::forward`] with the encoder's embeddings and first `f` layers outside the
    /// autodiff graph for `frozen = Some(f)` (see [`Self::encode_frames_with`]).
    pub fn forward_with(
        &self,
        obs: Tensor<5>,
        goal: Tensor<4>,
        history: Option<Tensor<3>>,
        coord_scale: f64,
        frozen: Option<usize>,
    ) -> VistaOutput {
        let k = obs.dims()[1];
        assert_eq!(
            k, self.context,
            "expected {} observation frames, got {k}",
            self.context
        );
        let (tokens, grid) = self.encode_samples(obs, goal, coord_scale, frozen);
        self.decode(tokens, grid, history)
    }

    /// Encoded frames `[B, k + 1, T, d]` (goal last) with the goal's tokens replaced by the mask
    /// token in the rows where `masked` `[B]` is 1 (0 keeps the goal; values in between
    /// blend). Errors without [`VistaConfig::goal_mask_prob`].
    pub fn mask_goals(&self, frames: Tensor<4>, masked: Tensor<1>) -> anyhow::Result<Tensor<4>> {
        let token = self
            .goal_mask
            .as_ref()
            .context("this model has no goal mask token (model.goal_mask_prob = 0)")?;
        let [b, f, t, d] = frames.dims();
        let keep = frames.clone().slice([0..b, 0..f - 1, 0..t, 0..d]);
        let goal = frames.slice([0..b, f - 1..f, 0..t, 0..d]);
        let m = masked.reshape([b, 1, 1, 1]);
        let mask = token.weight.val().reshape([1, 1, 1, d]);
        let goal = goal * (m.ones_like() - m.clone()) + mask * m;
        Ok(Tensor::cat(vec![keep, goal], 1))
    }

    /// The decoder and heads over already encoded frames `[B, k + 1, T, d]` (goal last).
    pub fn decode(
        &self,
        frames: Tensor<4>,
        grid: (usize, usize),
        history: Option<Tensor<3>>,
    ) -> VistaOutput {
        self.decode_with(frames, grid, history, None)
    }

    /// [`Self::decode`], with the decoder's linear layers in int8 when `int8` is this model's
    /// [`Int8Decoder`] (inference only).
    pub fn decode_with(
        &self,
        frames: Tensor<4>,
        grid: (usize, usize),
        history: Option<Tensor<3>>,
        int8: Option<&Int8Decoder>,
    ) -> VistaOutput {
        let [b, f, t, d] = frames.dims();
        let device = frames.device();
        // The pixel scan's tokens (last in each frame) leave the image tokens here, and only
        // the current frame's and the goal's are read.
        let (frames, t, pixel) = match &self.pixel_fusion {
            None => (frames, t, None),
            Some(pf) => {
                let p = pixel_scan::tokens_for(d);
                let profile = |i: usize| {
                    pixel_scan::profile_of(
                        frames
                            .clone()
                            .slice([0..b, i..i + 1, t - p..t, 0..d])
                            .reshape([b, p, d]),
                    )
                };
                let z = pf.forward(profile(f - 2), profile(f - 1));
                (frames.slice([0..b, 0..f, 0..t - p, 0..d]), t - p, Some(z))
            }
        };
        // [k + 1, d]. Without context images: the current observation and the goal, with
        // their own rows.
        let temporal = self.decoder.temporal_embedding.weight.val();
        let first = if self.context_images {
            0
        } else {
            f.saturating_sub(2)
        };
        let (frames, f) = (frames.slice([0..b, first..f, 0..t, 0..d]), f - first);
        let img_temporal = temporal.clone().slice([first..first + f, 0..d]);
        // The current observation and the goal, `[B, T, d]` each (the goal is the last frame,
        // the current observation the one before it), for the options that compare them.
        let pair = (self.goal_difference.is_some() || self.goal_fusion.is_some()).then(|| {
            let frame = |i: usize| {
                frames
                    .clone()
                    .slice([0..b, i..i + 1, 0..t, 0..d])
                    .reshape([b, t, d])
            };
            (frame(f - 2), frame(f - 1))
        });
        // Goal minus current frame, cell by cell.
        let difference = self
            .goal_difference
            .as_ref()
            .zip(pair.clone())
            .map(|(e, (current, goal))| goal - current + e.weight.val().unsqueeze::<3>());
        let fusion = self
            .goal_fusion
            .as_ref()
            .zip(pair)
            .map(|(g, (current, goal))| g.forward(current, goal));
        let fusion = match (fusion, pixel) {
            (Some(z), Some(p)) => Some(z + p),
            (z, p) => z.or(p),
        };
        let img = (frames + img_temporal.reshape([1, f, 1, d])).reshape([b, f * t, d]);
        let mut seq = vec![img];
        let image_frames = f + difference.is_some() as usize;
        seq.extend(difference);
        // [`ActionReadout::GoalFusion`]'s input: the comparison, then the mean history token.
        let mut action_input = self.action_from_fusion.then(|| {
            vec![fusion
                .clone()
                .expect("validated: action_readout goal_fusion needs a goal comparison")]
        });
        if let (Some(mlp), Some(hist)) = (&self.action_history, history) {
            let [_, nh, _] = hist.dims();
            assert_eq!(
                nh,
                self.context - 1,
                "expected {} history steps, got {nh}",
                self.context - 1
            );
            let hist = if self.step_length_history {
                step_lengths(hist)
            } else {
                hist
            };
            let tok = mlp.forward(hist);
            if let Some(parts) = action_input.as_mut() {
                parts.push(tok.clone().mean_dim(1).reshape([b, d]));
            }
            seq.push(tok + temporal.slice([0..nh, 0..d]).unsqueeze::<3>());
        }
        let readout = self.readout.weight.val().unsqueeze::<3>().expand([b, 2, d]);
        seq.push(match fusion {
            Some(z) => readout + z.unsqueeze_dim::<3>(1),
            None => readout,
        });
        let x = Tensor::cat(seq, 1);
        let rope = self.decoder.image_rope(image_frames, grid, d, &device);
        let out = self.decoder.forward_tail(x, 2, &rope, int8);
        let dist_tok = out.clone().slice([0..b, 0..1, 0..d]).reshape([b, d]);
        let act_tok = out.slice([0..b, 1..2, 0..d]).reshape([b, d]);
        let distance = self.distance_head.forward(dist_tok).reshape([b]);
        let goal = self.goal_head.as_ref().map(|h| h.forward(act_tok.clone()));
        let raw = self
            .action_head
            .forward(match action_input {
                Some(mut parts) => {
                    // Called without history, a history model reads "no history" as zeros.
                    if self.action_history.is_some() && parts.len() == 1 {
                        parts.push(Tensor::zeros([b, d], &device));
                    }
                    Tensor::cat(parts, 1)
                }
                None => act_tok,
            })
            .reshape([b, self.horizon, self.action_dim]);
        VistaOutput {
            distance,
            action: self.finish_action(raw),
            goal,
        }
    }

    /// [`Self::decode`] with the batch split into up to `shards` contiguous row ranges, each
    /// decoded on its own thread (see [`sharded`]). Rows are independent, so the outputs are the
    /// one-thread outputs.
    pub fn decode_sharded(
        &self,
        frames: Tensor<4>,
        grid: (usize, usize),
        history: Option<Tensor<3>>,
        shards: usize,
        int8: Option<&Int8Decoder>,
    ) -> VistaOutput {
        let [b, f, t, d] = frames.dims();
        sharded(b, shards, |r| {
            let h = history.as_ref().map(|h| {
                let [_, nh, c] = h.dims();
                h.clone().slice([r.clone(), 0..nh, 0..c])
            });
            self.decode_with(frames.clone().slice([r, 0..f, 0..t, 0..d]), grid, h, int8)
        })
    }

    /// [`Self::forward`] (evaluation: RoPE scale 1) sharded over rows like
    /// [`Self::decode_sharded`].
    pub fn forward_sharded(
        &self,
        obs: Tensor<5>,
        goal: Tensor<4>,
        history: Option<Tensor<3>>,
        shards: usize,
    ) -> VistaOutput {
        let [b, k, c, h, w] = obs.dims();
        sharded(b, shards, |r| {
            let hist = history.as_ref().map(|x| {
                let [_, nh, a] = x.dims();
                x.clone().slice([r.clone(), 0..nh, 0..a])
            });
            self.forward(
                obs.clone().slice([r.clone(), 0..k, 0..c, 0..h, 0..w]),
                goal.clone().slice([r, 0..c, 0..h, 0..w]),
                hist,
                1.0,
            )
        })
    }

    /// xy deltas → cumulative positions; (cos, sin) → unit vectors (x / max(‖x‖, 1e-12), as
    /// `F.normalize`). The clamp is on ‖x‖² so that an exactly zero (cos, sin) output has a zero
    /// gradient through the norm, as in PyTorch, rather than NaN from sqrt'(0).
    fn finish_action(&self, raw: Tensor<3>) -> Tensor<3> {
        let [b, l, a] = raw.dims();
        let xy = raw.clone().slice([0..b, 0..l, 0..2]).cumsum(1);
        if a == 2 {
            return xy;
        }
        let ang = raw.slice([0..b, 0..l, 2..4]);
        let norm = ang.clone().square().sum_dim(2).clamp_min(1e-24).sqrt();
        Tensor::cat(vec![xy, ang / norm], 2)
    }

    pub fn context(&self) -> usize {
        self.context
    }

    pub fn horizon(&self) -> usize {
        self.horizon
    }
}

/// Up to `shards` contiguous, near-equal row ranges covering `0..n` (at least one range, none
/// empty unless `n` is 0): how a batch is split over threads.
pub fn row_shards(n: usize, shards: usize) -> Vec<std::ops::Range<usize>> {
    let shards = shards.clamp(1, n.max(1));
    (0..shards)
        .map(|i| i * n / shards..(i + 1) * n / shards)
        .collect()
}

/// Runs `part` over the [`row_shards`] of a batch of `b` rows on rayon's pool, and stacks the
/// outputs in row order.
///
/// Why threads and not Burn's own: burn-flex is built without its `rayon` feature, so each op
/// runs on the calling thread. With that feature on, its per-op parallelism (gemm's internal
/// threads, parallel element-wise loops) measured no faster on this machine's two cores: the
/// cached navigation step went from 0.75 s on one thread to 0.77 s on two, and to 1.0–1.15 s
/// on one. Independent rows are coarse enough to keep both cores busy.
pub fn sharded(
    b: usize,
    shards: usize,
    part: impl Fn(std::ops::Range<usize>) -> VistaOutput + Sync,
) -> VistaOutput {
    use rayon::prelude::*;
    let ranges = row_shards(b, shards);
    if ranges.len() == 1 {
        return part(0..b);
    }
    let outs: Vec<VistaOutput> = ranges.into_par_iter().map(&part).collect();
    let goal: Option<Vec<_>> = outs.iter().map(|o| o.goal.clone()).collect();
    let (distance, action): (Vec<_>, Vec<_>) =
        outs.into_iter().map(|o| (o.distance, o.action)).unzip();
    VistaOutput {
        distance: Tensor::cat(distance, 0),
        action: Tensor::cat(action, 0),
        goal: goal.map(|g| Tensor::cat(g, 0)),
    }
}

/// safetensors metadata key holding the [`VistaConfig`] as JSON, so one exported file
/// rebuilds the model.
pub const META_MODEL_CONFIG: &str = "vista.model_config";

/// safetensors metadata key holding the width/height centre crop of the training frames as JSON
/// (a number, or `null` for none), so deployment prepares frames as training did.
pub const META_CROP_ASPECT: &str = "vista.crop_aspect";

impl Vista {
    /// The weights (PyTorch layout) and metadata for a deployment file.
    pub fn to_safetensors_parts(
        &self,
        config: &VistaConfig,
    ) -> (super::weights::TensorMap, super::weights::Metadata) {
        let mut meta = super::weights::Metadata::new();
        meta.insert("format".into(), "pt".into());
        meta.insert(
            META_MODEL_CONFIG.into(),
            serde_json::to_string(config).expect("config serializes"),
        );
        (super::weights::collect(self), meta)
    }

    /// Rebuilds a model from a `model.safetensors` written by training or `vista-export`
    /// (its config is in the metadata), loading the weights strictly.
    pub fn from_safetensors(
        path: &std::path::Path,
        device: &Device,
    ) -> Result<(Vista, VistaConfig), super::weights::WeightsError> {
        Self::from_safetensors_with_meta(path, device).map(|(m, c, _)| (m, c))
    }

    /// [`Self::from_safetensors`], also returning the file's metadata (e.g. the input frames'
    /// crop under [`META_CROP_ASPECT`]).
    pub fn from_safetensors_with_meta(
        path: &std::path::Path,
        device: &Device,
    ) -> Result<(Vista, VistaConfig, super::weights::Metadata), super::weights::WeightsError> {
        let (tensors, meta) = super::weights::read_safetensors(path)?;
        let bad = |message: String| super::weights::WeightsError::Format {
            path: path.to_path_buf(),
            message,
        };
        let json = meta.get(META_MODEL_CONFIG).ok_or_else(|| {
            bad(format!(
                "no `{META_MODEL_CONFIG}` metadata (not a VISTA checkpoint)"
            ))
        })?;
        let config: VistaConfig =
            serde_json::from_str(json).map_err(|e| bad(format!("{META_MODEL_CONFIG}: {e}")))?;
        config.validate().map_err(bad)?;
        let wrong = config.disagreements(&tensors);
        if !wrong.is_empty() {
            return Err(bad(format!(
                "`{META_MODEL_CONFIG}` disagrees with the tensors: {}",
                wrong.join("; ")
            )));
        }
        let model = super::weights::load(
            config.init(device),
            &tensors,
            true,
            &path.display().to_string(),
        )?;
        Ok((model, config, meta))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::weights;

    /// A step-length history sees only how far each step went: a turning history and a straight
    /// one of the same step lengths give the same output; the paper's displacement input does not.
    #[test]
    fn step_length_history_ignores_the_path_shape() {
        let device = Device::flex();
        let obs = Tensor::<5>::ones([1, 5, 3, 32, 32], &device);
        let goal = Tensor::<4>::ones([1, 3, 32, 32], &device);
        let rows = |rows: [[f32; 4]; 4]| Tensor::<3>::from_floats([rows], &device);
        // Steps of length 1, 0.5, 2, 0 along x, and the same lengths turning left.
        let straight = [
            [1.0, 0.0, 1.0, 0.0],
            [0.5, 0.0, 1.0, 0.0],
            [2.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
        ];
        let turning = [
            [0.6, 0.8, 0.8, 0.6],
            [0.3, 0.4, 0.8, 0.6],
            [0.0, 2.0, 0.0, 1.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let out = |m: &Vista, h: [[f32; 4]; 4]| {
            m.forward(obs.clone(), goal.clone(), Some(rows(h)), 1.0)
                .to_rows()
                .unwrap()
        };
        let base = VistaConfig {
            dropout: 0.0,
            ..VistaConfig::tiny(32)
        };
        let displacement = base.init(&device);
        let t = weights::collect(&displacement);
        let cfg = VistaConfig {
            history_input: HistoryInput::StepLength,
            ..base.clone()
        };
        let step_length = weights::load(cfg.init(&device), &t, true, "same weights").unwrap();
        assert_eq!(out(&step_length, straight), out(&step_length, turning));
        assert_ne!(out(&displacement, straight), out(&displacement, turning));
        // With the same weights, a step-length model on straight steps is the displacement
        // model on them: the straight rows already are [length, 0, 1, 0].
        assert_eq!(out(&step_length, straight), out(&displacement, straight));
        // Old checkpoints (no field) read as the paper's input.
        let old: VistaConfig = serde_json::from_str("{}").unwrap();
        assert_eq!(old.history_input, HistoryInput::Displacement);
        let text = serde_json::to_string(&cfg).unwrap();
        assert!(text.contains("\"history_input\":\"step_length\""), "{text}");
    }

    /// Without context images the earlier frames change nothing and the current frame does;
    /// with them (the same weights), the earlier frames count too.
    #[test]
    fn without_context_images_only_the_current_frame_and_the_goal_count() {
        use burn::tensor::TensorData;
        let device = Device::flex();
        let base = VistaConfig {
            dropout: 0.0,
            ..VistaConfig::tiny(32)
        };
        let full = base.init(&device);
        let cfg = VistaConfig {
            context_images: false,
            ..base
        };
        let t = weights::collect(&full);
        let current = weights::load(cfg.init(&device), &t, true, "same weights").unwrap();
        let ramp = |seed: usize| {
            Tensor::<5>::from_data(
                TensorData::new(
                    (0..5 * 3 * 32 * 32)
                        .map(|i| (((i * 31 + seed * 7) % 101) as f32 / 50.0) - 1.0)
                        .collect(),
                    [1, 5, 3, 32, 32],
                ),
                &device,
            )
        };
        let obs = ramp(0);
        // Other earlier frames (0..4), the same current frame (4).
        let other_past = Tensor::cat(
            vec![
                ramp(1).slice([0..1, 0..4, 0..3, 0..32, 0..32]),
                obs.clone().slice([0..1, 4..5, 0..3, 0..32, 0..32]),
            ],
            1,
        );
        // The same earlier frames, another current frame.
        let other_now = Tensor::cat(
            vec![
                obs.clone().slice([0..1, 0..4, 0..3, 0..32, 0..32]),
                ramp(2).slice([0..1, 4..5, 0..3, 0..32, 0..32]),
            ],
            1,
        );
        let goal = ramp(3)
            .slice([0..1, 0..1, 0..3, 0..32, 0..32])
            .reshape([1, 3, 32, 32]);
        let history = Tensor::<3>::from_floats([[[1.0, 0.1, 1.0, 0.0]; 4]], &device);
        let out = |m: &Vista, o: &Tensor<5>| {
            m.forward(o.clone(), goal.clone(), Some(history.clone()), 1.0)
                .to_rows()
                .unwrap()
        };
        assert_eq!(out(&current, &obs), out(&current, &other_past));
        assert_ne!(out(&current, &obs), out(&current, &other_now));
        assert_ne!(out(&full, &obs), out(&full, &other_past));
        let old: VistaConfig = serde_json::from_str("{}").unwrap();
        assert!(
            old.context_images,
            "old checkpoints read with context images"
        );
    }

    /// A model of `with`, the model of `base` holding the same weights but those under
    /// `extra` (which only `with` has), and `with`'s tensors.
    fn with_and_without(
        with: &VistaConfig,
        base: &VistaConfig,
        extra: &str,
        device: &Device,
    ) -> (Vista, Vista, weights::TensorMap) {
        let model = with.init(device);
        let t = weights::collect(&model);
        let mut shared = t.clone();
        shared.retain(|k, _| !k.starts_with(extra));
        let plain = weights::load(base.init(device), &shared, true, extra).unwrap();
        (model, plain, t)
    }

    /// The goal head adds a `[B, 2]` output and leaves the deployed outputs alone; its weights
    /// travel in the exported tensors, and a config that contradicts them is named.
    #[test]
    fn the_goal_head_adds_a_bearing_and_changes_nothing_else() {
        let device = Device::flex();
        let base = VistaConfig {
            dropout: 0.0,
            ..VistaConfig::tiny(32)
        };
        let with = VistaConfig {
            goal_head: true,
            ..base.clone()
        };
        let (model, plain, t) = with_and_without(&with, &base, "goal_head.", &device);
        assert!(t.contains_key("goal_head.fc2.weight"));
        assert_eq!(
            with.disagreements(&t),
            Vec::<String>::new(),
            "its own tensors agree"
        );
        assert_eq!(base.disagreements(&t), ["goal_head: config 0, tensors 1"]);
        let obs = Tensor::<5>::ones([2, 5, 3, 32, 32], &device) * 0.3;
        let goal = Tensor::<4>::zeros([2, 3, 32, 32], &device);
        let history = Tensor::<3>::from_floats([[[1.0, 0.1, 1.0, 0.0]; 4]; 2], &device);
        let run = |m: &Vista| m.forward(obs.clone(), goal.clone(), Some(history.clone()), 1.0);
        let (a, b) = (run(&model), run(&plain));
        assert_eq!(a.goal.as_ref().map(|g| g.dims()), Some([2, 2]));
        assert!(b.goal.is_none());
        assert_eq!(a.to_rows().unwrap(), b.to_rows().unwrap());
        let old: VistaConfig = serde_json::from_str("{}").unwrap();
        assert!(!old.goal_head, "old checkpoints read without a goal head");
    }

    /// The tiny config without dropout, and the same with `option` set.
    fn base_and(context_images: bool, option: fn(&mut VistaConfig)) -> (VistaConfig, VistaConfig) {
        let base = VistaConfig {
            dropout: 0.0,
            context_images,
            ..VistaConfig::tiny(32)
        };
        let mut with = base.clone();
        option(&mut with);
        (base, with)
    }

    /// The outputs for one sample of flat 32 × 32 frames: observations at 0.3, the goal at
    /// `goal`, a straight history.
    fn rows_for_goal(m: &Vista, goal: f64) -> Vec<RowOutput> {
        let device = Device::flex();
        let obs = Tensor::<5>::ones([1, 5, 3, 32, 32], &device) * 0.3;
        let goal = Tensor::<4>::ones([1, 3, 32, 32], &device) * goal;
        let history = Tensor::<3>::from_floats([[[1.0, 0.1, 1.0, 0.0]; 4]], &device);
        m.forward(obs, goal, Some(history), 1.0).to_rows().unwrap()
    }

    /// Difference tokens: their embedding starts at zero and travels in the tensors; with the
    /// rest of the weights the same, they make the output depend on how the goal differs from
    /// the current frame, with context images or without.
    #[test]
    fn goal_difference_tokens_are_attended_and_exported() {
        let device = Device::flex();
        for context_images in [true, false] {
            let (base, with) = base_and(context_images, |c| c.goal_difference = true);
            let (model, plain, t) = with_and_without(&with, &base, "goal_difference.", &device);
            let e = &t["goal_difference.weight"];
            assert_eq!(e.shape, [1, 32]);
            assert!(e.data.iter().all(|v| *v == 0.0));
            assert_eq!(
                base.disagreements(&t),
                ["goal_difference: config 0, tensors 1"]
            );
            let a = rows_for_goal(&model, -0.5);
            assert!(a[0].0.is_finite() && a[0].1.len() == 5);
            assert_ne!(
                a,
                rows_for_goal(&plain, -0.5),
                "context_images {context_images}"
            );
        }
    }

    /// The goal mask token travels in the tensors (a config without it is named); masking a
    /// row replaces its goal's tokens, so the row's output no longer depends on the goal
    /// image, and leaves the other rows alone. A model without the token refuses to mask.
    #[test]
    fn a_masked_goal_is_replaced_by_the_mask_token() {
        let device = Device::flex();
        let (base, with) = base_and(true, |c| c.goal_mask_prob = 0.25);
        let (model, plain, t) = with_and_without(&with, &base, "goal_mask.", &device);
        assert_eq!(t["goal_mask.weight"].shape, [1, 32]);
        assert_eq!(
            base.disagreements(&t),
            ["goal_mask_prob > 0: config 0, tensors 1"]
        );
        let frames = |goal: f32| {
            let obs = Tensor::<5>::ones([2, 5, 3, 32, 32], &device) * 0.3;
            let goal = Tensor::<4>::ones([2, 3, 32, 32], &device) * goal;
            let images = Tensor::cat(vec![obs, goal.unsqueeze_dim(1)], 1).reshape([12, 3, 32, 32]);
            let f = model.encode_frames(images, 1.0);
            let [_, t, d] = f.tokens.dims();
            (f.tokens.reshape([2, 6, t, d]), f.grid)
        };
        let history = || {
            Some(Tensor::<3>::from_floats(
                [[[1.0, 0.1, 1.0, 0.0]; 4]; 2],
                &device,
            ))
        };
        let masked = Tensor::<1>::from_floats([0.0, 1.0], &device);
        let run = |goal: f32| {
            let (tokens, grid) = frames(goal);
            let tokens = model.mask_goals(tokens, masked.clone()).unwrap();
            model.decode(tokens, grid, history()).to_rows().unwrap()
        };
        let (a, b) = (run(-0.5), run(0.9));
        assert_eq!(a[1], b[1], "a masked row must not see its goal");
        assert_ne!(a[0], b[0], "an unmasked row must see its goal");
        let (tokens, grid) = frames(-0.5);
        let unmasked = model
            .decode(tokens.clone(), grid, history())
            .to_rows()
            .unwrap();
        assert_eq!(a[0], unmasked[0]);
        assert_ne!(a[1], unmasked[1]);
        let e = plain.mask_goals(tokens, masked).unwrap_err();
        assert!(e.to_string().contains("goal_mask_prob"), "{e}");
        let bad = VistaConfig {
            goal_mask_prob: 1.0,
            ..base.clone()
        };
        assert!(bad.validate().unwrap_err().contains("goal_mask_prob"));
    }

    /// Goal fusion travels in the tensors (a config without it is named), and with the rest
    /// of the weights the same it makes the output depend on the goal, with context images or
    /// without.
    #[test]
    fn goal_fusion_reaches_the_readouts_and_is_exported() {
        let device = Device::flex();
        for context_images in [true, false] {
            let (base, with) = base_and(context_images, |c| c.goal_fusion = true);
            let (model, plain, t) = with_and_without(&with, &base, "goal_fusion.", &device);
            // The tiny model: one token per frame (32 px / 16 / 2) of width 32; [out, in].
            assert_eq!(t["goal_fusion.scan.weight"].shape, [16 * 8, 32]);
            assert_eq!(base.disagreements(&t), ["goal_fusion: config 0, tensors 1"]);
            assert_eq!(with.disagreements(&t), Vec::<String>::new());
            let wider = VistaConfig {
                goal_fusion_max_shift: 8,
                ..with.clone()
            };
            assert_eq!(
                wider.disagreements(&t),
                ["goal_fusion_max_shift: config 8, tensors 5"]
            );
            let a = rows_for_goal(&model, -0.5);
            assert!(a[0].0.is_finite() && a[0].1.len() == 5);
            assert_ne!(
                a,
                rows_for_goal(&plain, -0.5),
                "context_images {context_images}"
            );
            assert_ne!(a, rows_for_goal(&model, 0.8), "the goal moves the output");
        }
    }

    /// `base` with the goal-fusion readout and no dropout, validated, initialized, and its tensors.
    fn goal_fusion_readout(
        base: VistaConfig,
        device: &Device,
    ) -> (VistaConfig, Vista, weights::TensorMap) {
        let cfg = VistaConfig {
            dropout: 0.0,
            action_readout: ActionReadout::GoalFusion,
            ..base
        };
        cfg.validate().unwrap();
        let model = cfg.init(device);
        let t = weights::collect(&model);
        (cfg, model, t)
    }

    /// With the goal-fusion readout the waypoints read the comparison and the history, not the
    /// decoder: earlier frames move the distance but not one waypoint value, the history and the
    /// current frame do move them; the head's width is checked against the tensors.
    #[test]
    fn the_goal_fusion_readout_sees_only_the_comparison_and_the_history() {
        use burn::tensor::TensorData;
        let device = Device::flex();
        let (cfg, model, t) = goal_fusion_readout(
            VistaConfig {
                goal_fusion: true,
                ..VistaConfig::tiny(32)
            },
            &device,
        );
        // [hidden, in]: the comparison (32) and the mean history token (32).
        assert_eq!(t["action_head.fc1.weight"].shape, [16, 64]);
        assert_eq!(cfg.disagreements(&t), Vec::<String>::new());
        let decoder = VistaConfig {
            action_readout: ActionReadout::Decoder,
            ..cfg.clone()
        };
        assert_eq!(
            decoder.disagreements(&t),
            [
                "action_readout Decoder (with use_action_history true): action head inputs: \
              config 32, tensors 64"
            ]
        );
        let no_ah = VistaConfig {
            use_action_history: false,
            ..cfg.clone()
        };
        assert_eq!(no_ah.action_head_inputs(), 32);
        let ramp = |seed: usize| {
            Tensor::<5>::from_data(
                TensorData::new(
                    (0..5 * 3 * 32 * 32)
                        .map(|i| (((i * 31 + seed * 7) % 101) as f32 / 50.0) - 1.0)
                        .collect(),
                    [1, 5, 3, 32, 32],
                ),
                &device,
            )
        };
        let frames = |past: usize, now: usize| {
            Tensor::cat(
                vec![
                    ramp(past).slice([0..1, 0..4, 0..3, 0..32, 0..32]),
                    ramp(now).slice([0..1, 4..5, 0..3, 0..32, 0..32]),
                ],
                1,
            )
        };
        let goal = ramp(3)
            .slice([0..1, 0..1, 0..3, 0..32, 0..32])
            .reshape([1, 3, 32, 32]);
        let history = |step: f32| Tensor::<3>::from_floats([[[step, 0.0, 1.0, 0.0]; 4]], &device);
        let out = |obs: Tensor<5>, step: f32| {
            model
                .forward(obs, goal.clone(), Some(history(step)), 1.0)
                .to_rows()
                .unwrap()
                .remove(0)
        };
        let (d0, a0) = out(frames(0, 0), 1.0);
        let (d1, a1) = out(frames(1, 0), 1.0);
        assert_ne!(
            d0, d1,
            "earlier frames reach the distance through the decoder"
        );
        assert_eq!(a0, a1, "but not the waypoints");
        assert_ne!(
            a0,
            out(frames(0, 2), 1.0).1,
            "the current frame reaches them"
        );
        assert_ne!(a0, out(frames(0, 0), 3.0).1, "so does the history");
        let err = VistaConfig {
            goal_fusion: false,
            ..cfg
        }
        .validate()
        .unwrap_err();
        assert!(err.contains("needs goal_fusion"), "{err}");
        let old: VistaConfig = serde_json::from_str("{}").unwrap();
        assert_eq!(old.action_readout, ActionReadout::Decoder);
        let read: VistaConfig =
            serde_json::from_str(r#"{"action_readout": "goal_fusion"}"#).unwrap();
        assert_eq!(read.action_readout, ActionReadout::GoalFusion);
    }

    /// The pixel scan rides as extra tokens of every encoded frame, is read back in the decoder,
    /// and is recorded in the tensors. With it alone feeding the goal-fusion readout, a goal
    /// made brighter (the same standardized profile) moves the distance but no waypoint, and a
    /// goal turned sideways moves the waypoints.
    #[test]
    fn the_pixel_scan_travels_with_the_frames_and_alone_reaches_the_waypoints() {
        use burn::tensor::TensorData;
        let device = Device::flex();
        let (cfg, model, t) = goal_fusion_readout(
            VistaConfig {
                pixel_scan: true,
                ..VistaConfig::tiny(32)
            },
            &device,
        );
        assert_eq!(
            t["pixel_fusion.fc1.weight"].shape,
            [32, pixel_scan::FEATURES]
        );
        let plain = VistaConfig {
            pixel_scan: false,
            goal_fusion: true,
            ..cfg.clone()
        };
        assert!(plain
            .disagreements(&t)
            .contains(&"pixel_scan: config 0, tensors 1".to_string()));
        // 8 px patches allow a 48 px width, which 32 profile columns do not divide.
        let mut narrow = VistaConfig {
            image_size: [32, 48],
            ..cfg.clone()
        };
        narrow.encoder.patch_size = 8;
        assert!(narrow.validate().unwrap_err().contains("multiple of 32"));
        let image = |seed: usize, shift: usize| {
            let v: Vec<f32> = (0..3 * 32 * 32)
                .map(|i| {
                    let (ch, x) = (i / 1024, (i % 32 + shift) % 32);
                    ((x * 13 + ch * 5 + seed * 3) % 17) as f32 / 8.0 - 1.0
                })
                .collect();
            Tensor::<4>::from_data(TensorData::new(v, [1, 3, 32, 32]), &device)
        };
        let frames = model.encode_frames(image(0, 0), 1.0);
        // One projected token of the 32 px frame, then 192 profile values in 6 tokens of 32.
        assert_eq!(frames.tokens.dims(), [1, 1 + 6, 32]);
        let obs = Tensor::cat((0..5).map(|i| image(i, 0)).collect(), 0).reshape([1, 5, 3, 32, 32]);
        let history = Tensor::<3>::from_floats([[[1.0, 0.0, 1.0, 0.0]; 4]], &device);
        let out = |goal: Tensor<4>| {
            model
                .forward(obs.clone(), goal, Some(history.clone()), 1.0)
                .to_rows()
                .unwrap()
                .remove(0)
        };
        let goal = image(9, 0);
        let (d0, a0) = out(goal.clone());
        let (d1, a1) = out(goal * 1.5 + 0.25);
        assert_ne!(d0, d1, "the decoder sees the brighter goal");
        for (w0, w1) in a0.iter().zip(&a1) {
            for (x, y) in w0.iter().zip(w1) {
                assert!((x - y).abs() < 1e-4, "{a0:?} vs {a1:?}");
            }
        }
        assert_ne!(a0, out(image(9, 3)).1, "a turned goal turns the waypoints");
    }

    /// The authors start the temporal embedding at zero (Burn's Embedding draws N(0, 1)).
    #[test]
    fn temporal_embedding_starts_at_zero() {
        let m = VistaConfig::tiny(32).init(&Device::flex());
        let w = m.decoder.temporal_embedding.weight.val();
        assert_eq!(w.dims(), [6, 32]);
        assert_eq!(w.abs().max().into_scalar::<f32>(), 0.0);
    }

    /// An exactly zero (cos, sin) output has finite gradients (sqrt'(0) gave NaN).
    #[test]
    fn a_zero_heading_output_has_finite_gradients() {
        let device = Device::flex().autodiff();
        let cfg = VistaConfig {
            dropout: 0.0,
            ..VistaConfig::tiny(32)
        };
        let m = cfg.init(&device);
        let mut t = weights::collect(&m);
        for k in ["action_head.fc2.weight", "action_head.fc2.bias"] {
            t.get_mut(k).unwrap().data.fill(0.0);
        }
        let m = weights::load(cfg.init(&device), &t, true, "zeroed").unwrap();
        let obs = Tensor::<5>::ones([1, 5, 3, 32, 32], &device);
        let goal = Tensor::<4>::ones([1, 3, 32, 32], &device);
        let hist = Tensor::<3>::ones([1, 4, 4], &device);
        let out = m.forward(obs, goal, Some(hist), 1.0);
        let g = out.action.sum().backward();
        let grads = weights::collect_grads(&m, &g);
        assert!(!grads.is_empty());
        for (k, v) in &grads {
            assert!(
                v.data.iter().all(|x| x.is_finite()),
                "{k} has non-finite gradients"
            );
        }
    }
}
