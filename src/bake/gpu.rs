//! Placeholder while the wgpu backend is written.
use super::{Backend, BakeInput, BakeOutput};
use crate::bvh::Layout;
use anyhow::{Result, bail};

pub struct GpuBackend;

impl GpuBackend {
    pub fn new(_allow_software: bool) -> Result<Self> {
        bail!("no GPU adapter")
    }
    pub fn hardware_available() -> bool {
        false
    }
}

impl Backend for GpuBackend {
    fn name(&self) -> &'static str {
        "gpu"
    }
    fn adapter(&self) -> String {
        String::new()
    }
    fn layout(&self) -> Layout {
        Layout::Bvh2
    }
    fn bake(&mut self, _input: &BakeInput, _p: &(dyn Fn(u64, u64) + Sync)) -> Result<BakeOutput> {
        bail!("no GPU")
    }
}
