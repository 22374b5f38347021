//! Weight-space interpolation of two models of one architecture: `(1 − α)·a + α·b` for every
//! parameter and batch-norm statistic (WiSE-FT: Wortsman et al., "Robust fine-tuning of
//! zero-shot models", CVPR 2022). A model fine-tuned from another lies in the same basin, and
//! the weights between them trade what the fine-tuning gained (here: generated rooms) against
//! what it lost (here: real photos) more gently than stopping the fine-tuning early does.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::tensor::Tensor;

use crate::NetError;
use crate::model::IterNet;
use crate::tensors::{from_floats, to_floats};

/// Every float parameter and running statistic of a module (shape, values), in visiting order.
type Floats = Vec<(Vec<usize>, Vec<f32>)>;
type FloatsIter = std::vec::IntoIter<(Vec<usize>, Vec<f32>)>;

fn floats_of<M: Module>(module: &M) -> Floats {
    struct Collect(Floats);
    impl ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let (v, dims) = to_floats(param.val());
            self.0.push((dims.to_vec(), v));
        }
    }
    let mut collect = Collect(Vec::new());
    module.visit(&mut collect);
    collect.0
}

/// Writes the collected floats of `a` — blended `(1 − alpha)·a + alpha·b` where `b` is given —
/// into a module's floats, in order.
struct Blend {
    a: FloatsIter,
    /// `b`'s floats and `alpha`.
    b: Option<(FloatsIter, f32)>,
    mismatch: Option<String>,
}

impl Blend {
    /// The next values for a tensor of `dims`, or why there are none.
    fn next(&mut self, dims: &[usize]) -> Result<Vec<f32>, String> {
        let (da, a) = self.a.next().ok_or("a model has fewer tensors")?;
        if da != dims {
            return Err(format!("tensors of shape {da:?} and {dims:?}"));
        }
        let Some((b, w)) = self.b.as_mut() else {
            return Ok(a);
        };
        let (db, b) = b.next().ok_or("a model has fewer tensors")?;
        if db != dims {
            return Err(format!("tensors of shape {db:?} and {dims:?}"));
        }
        let w = *w;
        Ok(a.iter()
            .zip(&b)
            .map(|(x, y)| (1.0 - w) * x + w * y)
            .collect())
    }
}

impl ModuleMapper for Blend {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, t, _) = param.consume();
        let dims = t.dims();
        match self.next(&dims) {
            Ok(v) => Param::initialized(id, from_floats(v, dims, &t.device())),
            Err(m) => {
                self.mismatch.get_or_insert(m);
                Param::initialized(id, t)
            }
        }
    }
}

/// `a`'s floats, blended with `b`'s as `(1 − alpha)·a + alpha·b` where `b` is given, written
/// into `fresh`, a newly built module of the same architecture — so the result shares no
/// state with `a` or `b` (a clone of a burn module shares its batch-norm running statistics
/// with the original).
fn blend_into<M: Module>(fresh: M, a: &M, b: Option<(&M, f32)>) -> Result<M, String> {
    let mut blend = Blend {
        a: floats_of(a).into_iter(),
        b: b.map(|(b, alpha)| (floats_of(b).into_iter(), alpha)),
        mismatch: None,
    };
    let out = fresh.map(&mut blend);
    match blend.mismatch {
        Some(m) => Err(m),
        None if blend.a.next().is_some() => Err("a model has more tensors".into()),
        None => Ok(out),
    }
}

/// A copy of `of` written into `fresh` (a newly built module of the same architecture) that,
/// unlike `of.clone()`, shares no batch-norm running statistics with it.
pub(crate) fn detached_copy<M: Module>(fresh: M, of: &M) -> M {
    blend_into(fresh, of, None).expect("a module and a fresh one of its architecture")
}

impl IterNet {
    /// `(1 − alpha)·self + alpha·other`, parameter by parameter (see the module doc); `other`
    /// must be of the same configuration and `alpha` within [0, 1].
    pub fn interpolated(&self, other: &IterNet, alpha: f32) -> Result<IterNet, NetError> {
        if self.config != other.config {
            return Err(NetError::Config(format!(
                "cannot interpolate a `{}` model with a `{}` one",
                self.config.preset.name(),
                other.config.preset.name()
            )));
        }
        if self.depth.correction != other.depth.correction {
            return Err(NetError::Config(format!(
                "cannot interpolate a model with the {} semantic correction with one with the {}",
                self.depth.correction.name(),
                other.depth.correction.name()
            )));
        }
        if !(0.0..=1.0).contains(&alpha) {
            return Err(NetError::Config(format!(
                "interpolation weight {alpha} is not in [0, 1]"
            )));
        }
        let device = self.depth.side_heads[0].weight.val().device();
        let mut out = blend_into(
            IterNet::new(&self.config, &device),
            self,
            Some((other, alpha)),
        )
        .map_err(|m| NetError::Config(format!("models do not match: {m}")))?;
        out.canonical = self.canonical;
        out.depth.correction = self.depth.correction;
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use crate::model::IterNet;
    use crate::preset::Preset;
    use burn::tensor::Distribution;
    use burn::tensor::Tensor;

    #[test]
    fn the_ends_are_the_models_and_the_middle_is_their_mean() {
        let device = crate::cpu_device();
        let cfg = Preset::Tiny.config();
        let a = IterNet::new_seeded(&cfg, &device, 1);
        let b = IterNet::new_seeded(&cfg, &device, 2);
        let w = |m: &IterNet| m.depth.side_heads[2].weight.val();
        let at = |alpha| a.interpolated(&b, alpha).unwrap();
        let diff = |x: Tensor<4>, y: Tensor<4>| -> f32 { (x - y).abs().max().into_scalar() };
        assert_eq!(diff(w(&at(0.0)), w(&a)), 0.0);
        assert!(diff(w(&at(1.0)), w(&b)) < 1e-7);
        let mean = (w(&a) + w(&b)).mul_scalar(0.5);
        assert!(diff(w(&at(0.5)), mean) < 1e-6);
        // Running statistics blend too.
        let rm = |m: &IterNet| m.depth.encoder[1].layers[0].bn.running_mean.value_sync();
        let mut c = b.clone();
        c.depth.encoder[1].layers[0].bn.running_mean =
            burn::module::RunningState::new(crate::with_generator(|| {
                Tensor::<1>::random(
                    [cfg.depth_widths[1]],
                    Distribution::Uniform(1.0, 2.0),
                    &device,
                )
            }));
        let before = rm(&a);
        let half = a.interpolated(&c, 0.5).unwrap();
        let want = (rm(&a) + rm(&c)).mul_scalar(0.5);
        // The result shares no state with its inputs.
        let unchanged: f32 = (rm(&a) - before).abs().max().into_scalar();
        assert_eq!(unchanged, 0.0);
        let off: f32 = (rm(&half) - want).abs().max().into_scalar();
        assert!(off < 1e-6, "{off}");
        assert!(a.interpolated(&b, 1.5).is_err());
        let other = IterNet::new_seeded(&Preset::Small.config(), &device, 1);
        assert!(a.interpolated(&other, 0.5).is_err());
    }
}
