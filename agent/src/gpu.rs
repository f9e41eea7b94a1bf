//! The wgpu compute path for integral images: the same sum/count over the same focal-surface
//! points and bilinear samples as [`crate::integrate::integrate`], one invocation per virtual
//! pixel looping over the window's frames. Runs on any Vulkan or GL adapter, Mesa's lavapipe
//! (a CPU "GPU") included; the CPU path stays the default.

use crate::integrate::{Integral, VirtualView};
use crate::pose::{CameraPose, Pinhole};
use crate::preprocess::Frame;
use bytemuck::{Pod, Zeroable};
use wgpu::util::DeviceExt;

const SHADER: &str = r#"
struct Params { n: u32, frames: u32, f: f32, c: f32 };
struct Proj { r0: vec4<f32>, r1: vec4<f32>, r2: vec4<f32>, t: vec4<f32> };

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> points: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> projs: array<Proj>;
@group(0) @binding(3) var<storage, read> frames: array<f32>;
@group(0) @binding(4) var<storage, read_write> out_sum: array<f32>;
@group(0) @binding(5) var<storage, read_write> out_count: array<u32>;

fn finite(v: f32) -> bool {
    return (bitcast<u32>(v) & 0x7f800000u) != 0x7f800000u;
}

@compute @workgroup_size(8, 8)
fn main(@builtin(global_invocation_id) id: vec3<u32>) {
    let n = params.n;
    if (id.x >= n || id.y >= n) { return; }
    let i = id.y * n + id.x;
    let p = points[i];
    var sum = 0.0;
    var cnt = 0u;
    let lim = f32(n - 1u) - 1e-3;
    if (p.w > 0.5) {
        for (var k = 0u; k < params.frames; k = k + 1u) {
            let pr = projs[k];
            let qx = dot(pr.r0.xyz, p.xyz) + pr.t.x;
            let qy = dot(pr.r1.xyz, p.xyz) + pr.t.y;
            let qz = dot(pr.r2.xyz, p.xyz) + pr.t.z;
            if (qz > 1e-3) {
                let iz = params.f / qz;
                let x = params.c + qx * iz - 0.5;
                let y = params.c + qy * iz - 0.5;
                if (x >= 0.0 && y >= 0.0 && x <= lim && y <= lim) {
                    let x0 = u32(x);
                    let y0 = u32(y);
                    let fx = x - f32(x0);
                    let fy = y - f32(y0);
                    let b = k * n * n + y0 * n + x0;
                    let a00 = frames[b];
                    let a10 = frames[b + 1u];
                    let a01 = frames[b + n];
                    let a11 = frames[b + n + 1u];
                    let top = a00 + (a10 - a00) * fx;
                    let v = top + (a01 + (a11 - a01) * fx - top) * fy;
                    if (finite(v)) {
                        sum = sum + v;
                        cnt = cnt + 1u;
                    }
                }
            }
        }
    }
    out_sum[i] = sum;
    out_count[i] = cnt;
}
"#;

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Params {
    n: u32,
    frames: u32,
    f: f32,
    c: f32,
}

#[repr(C)]
#[derive(Clone, Copy, Pod, Zeroable)]
struct Proj {
    r: [[f32; 4]; 3],
    t: [f32; 4],
}

#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error("no GPU adapter (Vulkan or GL) found: {0}")]
    NoAdapter(String),
    #[error("the adapter refused a device: {0}")]
    Device(String),
    #[error("frames must be {n}x{n} like the view, got {got}x{got}")]
    FrameSize { n: u32, got: u32 },
    #[error("{0} frames of {1} px need more GPU memory than one storage buffer allows")]
    TooLarge(usize, u32),
    #[error("GPU readback failed: {0}")]
    Readback(String),
}

/// A device and the compiled integration pipeline.
#[derive(Debug)]
pub struct GpuIntegrator {
    device: wgpu::Device,
    queue: wgpu::Queue,
    pipeline: wgpu::ComputePipeline,
    /// Adapter name and type, e.g. "llvmpipe (LLVM 15.0.6, 256 bits) Cpu".
    pub adapter: String,
}

impl GpuIntegrator {
    /// Finds an adapter and compiles the shader. Errors say why, so callers can fall back to
    /// the CPU path and tell the user.
    pub fn new() -> Result<GpuIntegrator, GpuError> {
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
        desc.backends = wgpu::Backends::VULKAN | wgpu::Backends::GL;
        let instance = wgpu::Instance::new(desc);
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            ..Default::default()
        }))
        .map_err(|e| GpuError::NoAdapter(e.to_string()))?;
        let info = adapter.get_info();
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("aos-integrate"),
            required_features: wgpu::Features::empty(),
            required_limits: limits,
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| GpuError::Device(e.to_string()))?;
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("integrate.wgsl"),
            source: wgpu::ShaderSource::Wgsl(SHADER.into()),
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("integrate"),
            layout: None,
            module: &module,
            entry_point: Some("main"),
            compilation_options: Default::default(),
            cache: None,
        });
        Ok(GpuIntegrator { device, queue, pipeline, adapter: format!("{} {:?}", info.name, info.device_type) })
    }

    /// Integrates `frames` through `view`; the result matches the CPU path's.
    pub fn integrate(
        &self,
        view: &VirtualView,
        frames: &[(&Frame, &CameraPose)],
        pin: &Pinhole,
    ) -> Result<Integral, GpuError> {
        let n = view.pin.size;
        let px = (n as usize) * (n as usize);
        if let Some((f, _)) = frames.iter().find(|(f, _)| f.size != n) {
            return Err(GpuError::FrameSize { n, got: f.size });
        }
        let frame_bytes = (frames.len() * px * 4) as u64;
        if frame_bytes > self.device.limits().max_storage_buffer_binding_size {
            return Err(GpuError::TooLarge(frames.len(), n));
        }
        let points: Vec<[f32; 4]> =
            view.points().map(|p| if p.x.is_finite() { [p.x, p.y, p.z, 1.0] } else { [0.0; 4] }).collect();
        let projs: Vec<Proj> = frames
            .iter()
            .map(|(_, pose)| {
                let inv = pose.0.inverse();
                let r = inv.rotation.to_rotation_matrix().into_inner().cast::<f32>();
                let t = inv.translation.vector.cast::<f32>();
                Proj { r: [0, 1, 2].map(|i| [r[(i, 0)], r[(i, 1)], r[(i, 2)], 0.0]), t: [t.x, t.y, t.z, 0.0] }
            })
            .collect();
        let mut data = Vec::with_capacity(frames.len() * px);
        for (f, _) in frames {
            data.extend_from_slice(&f.data);
        }
        let params = Params { n, frames: frames.len() as u32, f: pin.focal() as f32, c: pin.size as f32 / 2.0 };
        let d = &self.device;
        let init = |label, contents: &[u8], usage| {
            d.create_buffer_init(&wgpu::util::BufferInitDescriptor { label: Some(label), contents, usage })
        };
        let storage = wgpu::BufferUsages::STORAGE;
        let params_buf = init("params", bytemuck::bytes_of(&params), wgpu::BufferUsages::UNIFORM);
        let points_buf = init("points", bytemuck::cast_slice(&points), storage);
        // An empty window still needs a non-empty binding.
        let projs_buf =
            init("projs", if projs.is_empty() { &[0u8; 64] } else { bytemuck::cast_slice(&projs) }, storage);
        let frames_buf = init("frames", if data.is_empty() { &[0u8; 4] } else { bytemuck::cast_slice(&data) }, storage);
        let out_usage = wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC;
        let size = (px * 4) as u64;
        let mk = |label, usage| {
            d.create_buffer(&wgpu::BufferDescriptor { label: Some(label), size, usage, mapped_at_creation: false })
        };
        let sum_buf = mk("sum", out_usage);
        let count_buf = mk("count", out_usage);
        let read_usage = wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST;
        let sum_read = mk("sum-read", read_usage);
        let count_read = mk("count-read", read_usage);
        let layout = self.pipeline.get_bind_group_layout(0);
        let entries: Vec<wgpu::BindGroupEntry> =
            [&params_buf, &points_buf, &projs_buf, &frames_buf, &sum_buf, &count_buf]
                .iter()
                .enumerate()
                .map(|(i, b)| wgpu::BindGroupEntry { binding: i as u32, resource: b.as_entire_binding() })
                .collect();
        let bind = d.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("integrate"),
            layout: &layout,
            entries: &entries,
        });
        let mut enc = d.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: Some("integrate") });
        {
            let mut pass = enc
                .begin_compute_pass(&wgpu::ComputePassDescriptor { label: Some("integrate"), timestamp_writes: None });
            pass.set_pipeline(&self.pipeline);
            pass.set_bind_group(0, &bind, &[]);
            pass.dispatch_workgroups(n.div_ceil(8), n.div_ceil(8), 1);
        }
        enc.copy_buffer_to_buffer(&sum_buf, 0, &sum_read, 0, size);
        enc.copy_buffer_to_buffer(&count_buf, 0, &count_read, 0, size);
        self.queue.submit([enc.finish()]);
        let read = |b: &wgpu::Buffer| -> Result<Vec<u8>, GpuError> {
            let (tx, rx) = std::sync::mpsc::channel();
            b.map_async(wgpu::MapMode::Read, .., move |r| {
                let _ = tx.send(r);
            });
            d.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| GpuError::Readback(e.to_string()))?;
            rx.recv().map_err(|e| GpuError::Readback(e.to_string()))?.map_err(|e| GpuError::Readback(e.to_string()))?;
            let bytes = b.get_mapped_range(..).map_err(|e| GpuError::Readback(e.to_string()))?.to_vec();
            b.unmap();
            Ok(bytes)
        };
        let sums: Vec<f32> = bytemuck::cast_slice(&read(&sum_read)?).to_vec();
        let counts: Vec<u32> = bytemuck::cast_slice(&read(&count_read)?).to_vec();
        let count: Vec<u16> = counts.iter().map(|c| (*c).min(u32::from(u16::MAX)) as u16).collect();
        let values = sums.iter().zip(&count).map(|(s, c)| if *c > 0 { s / f32::from(*c) } else { f32::NAN }).collect();
        Ok(Integral { size: n, values, count })
    }
}
