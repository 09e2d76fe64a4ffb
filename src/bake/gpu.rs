//! The wgpu compute backend: the same `BakeInput` as the CPU backend, one invocation per sample.
//!
//! Setup is plain and explicit (as in the wgpu examples): pick the best adapter, create a device
//! with the adapter's limits, build one pipeline specialised from the effect plan (override
//! constants), upload lights, materials, tile lists and the obvhs BVH2 as storage buffers, then
//! dispatch the samples in chunks. Chunks keep every binding within the adapter's
//! `max_storage_buffer_binding_size` and are sized from the measured rate so no dispatch runs
//! longer than ~0.25 s (well inside a 2 s OS watchdog such as Windows TDR).

use super::{Backend, BakeInput, BakeOutput, Counters};
use crate::bvh::Layout;
use crate::raster::Sample;
use anyhow::{Context, Result, anyhow, bail};
use bytemuck::{Pod, Zeroable};
use std::sync::{Arc, Mutex};
use std::time::Instant;
use wgpu::util::DeviceExt;

const SHADER: &str = concat!(
    include_str!("../../shaders/lighting.wgsl"),
    include_str!("../../shaders/occlusion.wgsl"),
    include_str!("../../shaders/bake.wgsl"),
);
const WG: u32 = 64;
/// Target wall time of one dispatch.
const TARGET_DISPATCH_S: f64 = 0.25;
/// Largest BVH depth the shader's fixed stack handles.
const MAX_DEPTH: usize = 64;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    ambient: [f32; 3],
    sample_offset: u32,
    sample_count: u32,
    shadow_samples: u32,
    adaptive_k: u32,
    tile_count: u32,
    scene_scale: f32,
    far: f32,
    /// World → occlusion space (`Occluders::space`).
    space: f32,
    _pad: u32,
}

pub struct GpuBackend {
    device: wgpu::Device,
    queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    limits: wgpu::Limits,
    /// Set by the device-lost callback.
    lost: Arc<Mutex<Option<String>>>,
    /// The first error no error scope caught (wgpu's default handler would panic).
    uncaptured: Arc<Mutex<Option<String>>>,
    fault: Option<Fault>,
}

/// Failures the failure-path tests provoke through the real wgpu calls (lavapipe will not run
/// out of memory or lose its device on demand). Never set by the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fault {
    /// The shader source gets a syntax error: pipeline creation fails validation.
    InvalidShader,
    /// A buffer larger than the adapter's `max_buffer_size` is requested.
    OversizedBuffer,
    /// The device is destroyed before the first dispatch.
    DeviceLost,
}

fn rank(t: wgpu::DeviceType) -> u32 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 4,
        wgpu::DeviceType::IntegratedGpu => 3,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 1,
        wgpu::DeviceType::Other => 0,
    }
}

fn instance() -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = wgpu::Backends::VULKAN | wgpu::Backends::METAL | wgpu::Backends::DX12;
    wgpu::Instance::new(desc)
}

/// Adapters best first: discrete > integrated > virtual > CPU/software.
fn adapters() -> Vec<wgpu::Adapter> {
    let inst = instance();
    let mut a = pollster::block_on(inst.enumerate_adapters(wgpu::Backends::all()));
    a.sort_by_key(|x| std::cmp::Reverse(rank(x.get_info().device_type)));
    a
}

/// [`GpuBackend::hardware_available`] answered on a thread of its own while the level loads
/// (the load is mostly one thread; the second core would idle). Dropping it waits for the
/// thread, so the process never exits while a driver is being enumerated.
pub struct HardwareProbe(Option<std::thread::JoinHandle<()>>);

impl HardwareProbe {
    pub fn start() -> Self {
        let h = std::thread::Builder::new()
            .name("lumel-gpu-probe".into())
            .spawn(|| {
                GpuBackend::hardware_available();
            });
        // No thread to be had: `hardware_available` answers in line when asked.
        HardwareProbe(h.ok())
    }
}

impl Drop for HardwareProbe {
    fn drop(&mut self) {
        if let Some(h) = self.0.take() {
            let _ = h.join();
        }
    }
}

impl GpuBackend {
    /// Is there a hardware GPU (not a software rasteriser)? `--backend auto` asks this. Asked
    /// once per process: the driver enumeration (tens of ms, loading each driver) is not repeated
    /// per level, and a [`HardwareProbe`] started early has usually answered by the time a level
    /// is loaded.
    pub fn hardware_available() -> bool {
        static HARDWARE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
        *HARDWARE.get_or_init(|| {
            adapters()
                .iter()
                .any(|a| rank(a.get_info().device_type) >= 2)
        })
    }

    /// The best adapter; `allow_software` admits CPU adapters such as lavapipe.
    pub fn new(allow_software: bool) -> Result<Self> {
        let list = adapters();
        let adapter = list
            .into_iter()
            .find(|a| allow_software || rank(a.get_info().device_type) >= 2)
            .ok_or_else(|| {
                anyhow!("no GPU adapter found (install a Vulkan driver; for CI, Debian's mesa-vulkan-drivers provides lavapipe)")
            })?;
        let info = adapter.get_info();
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("lumel"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            ..Default::default()
        }))
        .with_context(|| format!("cannot open GPU device on {}", info.name))?;
        let lost = Arc::new(Mutex::new(None));
        let l2 = lost.clone();
        device.set_device_lost_callback(move |reason, msg| {
            *l2.lock().unwrap_or_else(|e| e.into_inner()) = Some(format!("{reason:?}: {msg}"));
        });
        let uncaptured = Arc::new(Mutex::new(None));
        let u2 = uncaptured.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            u2.lock()
                .unwrap_or_else(|e| e.into_inner())
                .get_or_insert_with(|| e.to_string());
        }));
        Ok(GpuBackend {
            device,
            queue,
            info,
            limits,
            lost,
            uncaptured,
            fault: None,
        })
    }

    /// The device's limits (the binding and buffer sizes chunks are fitted to).
    pub fn limits(&self) -> &wgpu::Limits {
        &self.limits
    }

    /// Provoke `fault` in the next bake (failure-path tests only).
    pub fn inject_fault(&mut self, fault: Fault) {
        self.fault = Some(fault);
    }

    /// Device loss or an error outside any scope turns into an error here, never a panic.
    fn check_health(&self) -> Result<()> {
        if let Some(m) = self.lost.lock().unwrap_or_else(|e| e.into_inner()).clone() {
            bail!("GPU device lost ({m})");
        }
        if let Some(m) = self
            .uncaptured
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
        {
            bail!("GPU error: {m}");
        }
        Ok(())
    }

    fn storage(&self, label: &str, bytes: &[u8]) -> Result<wgpu::Buffer> {
        let max = self.limits.max_storage_buffer_binding_size as usize;
        if bytes.len() > max {
            bail!(
                "{label} needs {} MiB but the adapter binds at most {} MiB",
                bytes.len() >> 20,
                max >> 20
            );
        }
        // Empty bindings are not allowed: pad to a few elements of the largest struct (80 B).
        let data: Vec<u8> = if bytes.is_empty() {
            vec![0; 256]
        } else {
            bytes.to_vec()
        };
        Ok(self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: &data,
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            }))
    }
}

impl Backend for GpuBackend {
    fn name(&self) -> &'static str {
        "gpu"
    }

    fn adapter(&self) -> String {
        format!(
            "{} ({:?}, {:?}, driver {} {})",
            self.info.name,
            self.info.device_type,
            self.info.backend,
            self.info.driver,
            self.info.driver_info
        )
    }

    fn layout(&self) -> Layout {
        Layout::Bvh2
    }

    fn bake(
        &mut self,
        input: &BakeInput,
        progress: &(dyn Fn(u64, u64) + Sync),
    ) -> Result<BakeOutput> {
        let n = input.samples.len();
        if n == 0 {
            return Ok(BakeOutput {
                irradiance: Vec::new(),
                counters: Counters::default(),
            });
        }
        let dev = &self.device;
        let v = input.variant;
        let shadows = v.shadows && !input.occluders.is_empty();
        let (nodes, tris): (Vec<u8>, Vec<u8>) = match input.occluders.bvh2() {
            Some(b) if shadows => {
                let depth = b.depth(0);
                if depth > MAX_DEPTH {
                    bail!("BVH depth {depth} exceeds the GPU traversal stack ({MAX_DEPTH})");
                }
                (
                    bytemuck::cast_slice(&b.nodes).to_vec(),
                    bytemuck::cast_slice(&input.occluders.tris).to_vec(),
                )
            }
            _ => (Vec::new(), Vec::new()),
        };
        self.check_health()?;
        let source = if self.fault == Some(Fault::InvalidShader) {
            format!("{SHADER}\nfn injected_fault( {{")
        } else {
            SHADER.to_string()
        };
        let scope = dev.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = dev.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("lumel bake"),
            source: wgpu::ShaderSource::Wgsl(source.into()),
        });
        let b = |x: bool| if x { 1.0 } else { 0.0 };
        let constants = [
            ("HAS_AMBIENT", b(v.ambient)),
            ("HAS_SPOT", b(v.spot)),
            ("HAS_DIRECTIONAL", b(v.directional)),
            ("HAS_POLYNOMIAL", b(v.polynomial)),
            ("HAS_SPHERE", b(v.sphere)),
            ("HAS_SHADOWS", b(shadows)),
            ("WG", WG as f64),
        ];
        let pipeline = dev.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("lumel bake"),
            layout: None,
            module: &module,
            entry_point: Some("main"),
            compilation_options: wgpu::PipelineCompilationOptions {
                constants: &constants,
                zero_initialize_workgroup_memory: false,
            },
            cache: None,
        });
        if let Some(e) = pollster::block_on(scope.pop()) {
            bail!("GPU pipeline failed to build: {e}");
        }

        // Allocation failures: out of memory, or a size the device refuses (validation).
        let oom = dev.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let invalid = dev.push_error_scope(wgpu::ErrorFilter::Validation);
        let lights = self.storage("lights", bytemuck::cast_slice(input.lights))?;
        let materials = self.storage("materials", bytemuck::cast_slice(input.materials))?;
        let mut tiles: Vec<u32> = input.tiles.offsets.clone();
        tiles.extend_from_slice(&input.tiles.lights);
        let tiles_buf = self.storage("tile light lists", bytemuck::cast_slice(&tiles))?;
        let nodes_buf = self.storage("BVH nodes", &nodes)?;
        let tris_buf = self.storage("BVH triangles", &tris)?;

        // Chunk size: bounded by the binding limit of the samples and results buffers.
        let max_bind = self.limits.max_storage_buffer_binding_size as usize;
        let max_groups = self.limits.max_compute_workgroups_per_dimension as usize;
        let cap = (max_bind / std::mem::size_of::<Sample>())
            .min(max_groups * WG as usize)
            .min(1 << 22)
            / crate::plan::TILE
            * crate::plan::TILE;
        let cap = cap.max(crate::plan::TILE);
        let samples_buf = dev.create_buffer(&wgpu::BufferDescriptor {
            label: Some("samples"),
            size: (cap * std::mem::size_of::<Sample>()) as u64,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let result_size = (cap * 16) as u64;
        let result_buf = dev.create_buffer(&wgpu::BufferDescriptor {
            label: Some("result"),
            size: result_size,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let counters_buf = dev.create_buffer(&wgpu::BufferDescriptor {
            label: Some("counters"),
            size: 8,
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let readback = dev.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: result_size + 8,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let params_buf = dev.create_buffer(&wgpu::BufferDescriptor {
            label: Some("params"),
            size: std::mem::size_of::<Params>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        if self.fault == Some(Fault::OversizedBuffer) {
            let _ = dev.create_buffer(&wgpu::BufferDescriptor {
                label: Some("injected oversized buffer"),
                size: self.limits.max_buffer_size.saturating_add(1 << 20),
                usage: wgpu::BufferUsages::STORAGE,
                mapped_at_creation: false,
            });
        }
        if let Some(e) = pollster::block_on(invalid.pop()) {
            bail!("GPU buffer allocation failed: {e}");
        }
        if let Some(e) = pollster::block_on(oom.pop()) {
            bail!("GPU out of memory: {e}");
        }
        if self.fault == Some(Fault::DeviceLost) {
            dev.destroy();
        }
        let layout = pipeline.get_bind_group_layout(0);
        let entries = [
            (0, &samples_buf),
            (1, &lights),
            (2, &materials),
            (3, &tiles_buf),
            (4, &nodes_buf),
            (5, &tris_buf),
            (6, &result_buf),
            (7, &counters_buf),
            (8, &params_buf),
        ];
        let bind = dev.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("lumel bake"),
            layout: &layout,
            entries: &entries
                .iter()
                .map(|(i, buf)| wgpu::BindGroupEntry {
                    binding: *i,
                    resource: buf.as_entire_binding(),
                })
                .collect::<Vec<_>>(),
        });

        let mut irradiance = Vec::with_capacity(n);
        let mut counters = Counters::default();
        let mut chunk = (16 * 1024).min(cap);
        let mut offset = 0usize;
        while offset < n {
            let count = chunk.min(n - offset);
            let started = Instant::now();
            self.queue.write_buffer(
                &samples_buf,
                0,
                bytemuck::cast_slice(&input.samples[offset..offset + count]),
            );
            self.queue.write_buffer(&counters_buf, 0, &[0u8; 8]);
            let params = Params {
                ambient: input.ambient,
                sample_offset: offset as u32,
                sample_count: count as u32,
                shadow_samples: input.shadow_samples,
                adaptive_k: input.adaptive_k,
                tile_count: (input.tiles.offsets.len() - 1) as u32,
                scene_scale: input.scene_scale,
                far: input.far,
                space: input.occluders.space,
                _pad: 0,
            };
            self.queue
                .write_buffer(&params_buf, 0, bytemuck::bytes_of(&params));
            let mut enc = dev.create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("bake chunk"),
            });
            {
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some("bake"),
                    timestamp_writes: None,
                });
                pass.set_pipeline(&pipeline);
                pass.set_bind_group(0, &bind, &[]);
                pass.dispatch_workgroups((count as u32).div_ceil(WG), 1, 1);
            }
            let bytes = (count * 16) as u64;
            enc.copy_buffer_to_buffer(&result_buf, 0, &readback, 0, bytes);
            enc.copy_buffer_to_buffer(&counters_buf, 0, &readback, result_size, 8);
            self.queue.submit([enc.finish()]);
            self.check_health()?;
            let slice = readback.slice(..);
            let (tx, rx) = std::sync::mpsc::channel();
            slice.map_async(wgpu::MapMode::Read, move |r| {
                let _ = tx.send(r);
            });
            dev.poll(wgpu::PollType::wait_indefinitely())
                .map_err(|e| anyhow!("GPU wait failed: {e}"))?;
            self.check_health()?;
            rx.recv()
                .map_err(|_| anyhow!("GPU readback was abandoned"))?
                .map_err(|e| anyhow!("GPU readback failed: {e}"))?;
            {
                let data = slice
                    .get_mapped_range()
                    .map_err(|e| anyhow!("GPU readback failed: {e:?}"))?;
                let res: &[[f32; 4]] = bytemuck::cast_slice(&data[..bytes as usize]);
                irradiance.extend(res.iter().map(|r| [r[0], r[1], r[2]]));
                let c: &[u32] =
                    bytemuck::cast_slice(&data[result_size as usize..result_size as usize + 8]);
                counters.light_evaluations += c[0] as u64;
                counters.shadow_rays += c[1] as u64;
            }
            readback.unmap();
            offset += count;
            progress(offset as u64, n as u64);
            log::debug!(
                "gpu chunk: {count} samples at {offset}, {:.3} s",
                started.elapsed().as_secs_f64()
            );
            // Size the next chunk from the measured rate.
            let dt = started.elapsed().as_secs_f64().max(1e-4);
            let ideal = (count as f64 * TARGET_DISPATCH_S / dt) as usize;
            chunk = (ideal.clamp(crate::plan::TILE, cap) / crate::plan::TILE) * crate::plan::TILE;
        }
        Ok(BakeOutput {
            irradiance,
            counters,
        })
    }
}
