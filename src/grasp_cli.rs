//! `vsgrasp grasp-maps`: run a grasp synthesiser on a saved depth image, write Q/Φ/W as
//! false-colour PNGs with the best grasp drawn, print the best grasp as JSON, and optionally
//! dump the raw GG-CNN head outputs for checking a converted model against its framework.

use hal::{DepthImage, Intrinsics};
use perception::grasp::postprocess::{postprocess, PostprocessConfig};
use perception::grasp::preprocess::{CropWindow, Preprocessed};
use perception::grasp::{AntipodalSynthesizer, GraspMaps, GraspSynthesizer};
use perception::grasp::{RawOutputs, INPUT_SIZE};
use safetensors::{Dtype, SafeTensors};
use std::path::{Path, PathBuf};

/// Arguments of `vsgrasp grasp-maps`.
#[derive(Debug, Clone, clap::Args)]
pub struct GraspMapsArgs {
    /// Depth image: 16-bit PNG in millimetres (0 = no depth), or a float32 `.npy` or
    /// `.safetensors` tensor in metres (NaN = no depth).
    #[arg(long)]
    pub depth: PathBuf,
    /// Tensor name inside a safetensors depth file (needed when it holds more than one).
    #[arg(long)]
    pub tensor: Option<String>,
    #[command(flatten)]
    pub synthesizer: crate::sim_cli::SynthesizerArgs,
    /// Camera intrinsics as `fx,fy,cx,cy` in pixels. Default: the D415 colour stream at
    /// 640x480 (fx = fy = 615, centred principal point), centred on the image for other sizes.
    #[arg(long)]
    pub intrinsics: Option<String>,
    /// Output directory for quality.png, angle.png, width.png.
    #[arg(long)]
    pub out: PathBuf,
    /// Write the four raw network outputs (300x300 float32; keys pos, cos, sin, width) here.
    #[arg(long)]
    pub dump_raw: Option<PathBuf>,
    /// The depth file already is the 300x300 network input (pre-processed); needs
    /// --synthesizer ggcnn.
    #[arg(long)]
    pub preprocessed: bool,
}

/// Reads a depth image in metres (see [`GraspMapsArgs::depth`]).
pub fn read_depth(path: &Path, tensor: Option<&str>) -> Result<DepthImage, String> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .unwrap_or_default();
    let bytes = std::fs::read(path)
        .map_err(|e| format!("cannot read depth file {}: {e}", path.display()))?;
    let (w, h, data_m) = match ext.as_str() {
        "png" => read_png_mm(&bytes).map_err(|e| format!("{}: {e}", path.display()))?,
        "npy" => read_npy_f32(&bytes).map_err(|e| format!("{}: {e}", path.display()))?,
        "safetensors" => {
            read_safetensors_f32(&bytes, tensor).map_err(|e| format!("{}: {e}", path.display()))?
        }
        _ => {
            return Err(format!(
                "{}: unknown depth format (expected .png, .npy or .safetensors)",
                path.display()
            ))
        }
    };
    Ok(DepthImage {
        width: w as u32,
        height: h as u32,
        data_m,
    })
}

/// A 16-bit greyscale PNG in millimetres → metres, 0 → NaN.
fn read_png_mm(bytes: &[u8]) -> Result<(usize, usize, Vec<f32>), String> {
    let img = image::load_from_memory_with_format(bytes, image::ImageFormat::Png)
        .map_err(|e| format!("bad PNG: {e}"))?;
    let image::DynamicImage::ImageLuma16(g) = img else {
        return Err(format!(
            "PNG must be 16-bit greyscale depth in millimetres, this one is {:?}",
            img.color()
        ));
    };
    let (w, h) = (g.width() as usize, g.height() as usize);
    let data = g
        .into_raw()
        .into_iter()
        .map(|mm| {
            if mm == 0 {
                f32::NAN
            } else {
                mm as f32 / 1000.0
            }
        })
        .collect();
    Ok((w, h, data))
}

/// A 2-D little-endian float32 C-order `.npy` array.
fn read_npy_f32(bytes: &[u8]) -> Result<(usize, usize, Vec<f32>), String> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err("not a .npy file".into());
    }
    let (hlen, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => return Err(format!("unsupported .npy version {v}")),
    };
    let header = bytes
        .get(start..start + hlen)
        .and_then(|h| std::str::from_utf8(h).ok())
        .ok_or("truncated .npy header")?;
    let squeezed: String = header.chars().filter(|c| !c.is_whitespace()).collect();
    if !squeezed.contains("'descr':'<f4'") {
        return Err(format!(
            "array must be little-endian float32 ('<f4'), header: {header}"
        ));
    }
    if squeezed.contains("'fortran_order':True") {
        return Err("array must be C-ordered, not Fortran-ordered".into());
    }
    let shape = squeezed
        .split("'shape':(")
        .nth(1)
        .and_then(|s| s.split(')').next())
        .ok_or("no shape in .npy header")?;
    let dims: Vec<usize> = shape
        .split(',')
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>().map_err(|_| format!("bad shape {shape}")))
        .collect::<Result<_, _>>()?;
    let (h, w) = match dims[..] {
        [h, w] => (h, w),
        [h, w, 1] | [1, h, w] => (h, w),
        _ => return Err(format!("depth array must be 2-D, shape is ({shape})")),
    };
    let data = &bytes[start + hlen..];
    if data.len() != h * w * 4 {
        return Err(format!("{} data bytes for shape ({shape})", data.len()));
    }
    Ok((
        w,
        h,
        data.chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect(),
    ))
}

/// A 2-D float32 tensor from a safetensors file (by name, or the only one).
fn read_safetensors_f32(
    bytes: &[u8],
    name: Option<&str>,
) -> Result<(usize, usize, Vec<f32>), String> {
    let st = SafeTensors::deserialize(bytes).map_err(|e| format!("not a safetensors file: {e}"))?;
    let name = match name {
        Some(n) => n.to_string(),
        None => {
            let mut names: Vec<&String> = st.names();
            names.sort();
            if names.len() != 1 {
                return Err(format!(
                    "holds {} tensors, choose one with --tensor: {}",
                    names.len(),
                    names
                        .iter()
                        .map(|s| s.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ));
            }
            names[0].clone()
        }
    };
    let t = st
        .tensor(&name)
        .map_err(|_| format!("no tensor named `{name}`"))?;
    if t.dtype() != Dtype::F32 {
        return Err(format!("tensor `{name}` is {:?}, expected F32", t.dtype()));
    }
    let (h, w) = match t.shape() {
        [h, w] | [h, w, 1] | [1, h, w] | [1, h, w, 1] => (*h, *w),
        s => return Err(format!("tensor `{name}` must be 2-D, shape is {s:?}")),
    };
    Ok((
        w,
        h,
        t.data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect(),
    ))
}

/// `fx,fy,cx,cy` for an image of the given size, or the default (see [`GraspMapsArgs`]).
pub fn parse_intrinsics(
    spec: Option<&str>,
    width_px: u32,
    height_px: u32,
) -> Result<Intrinsics, String> {
    let k = match spec {
        Some(s) => {
            let v: Vec<f64> = s
                .split(',')
                .map(|x| {
                    x.trim()
                        .parse::<f64>()
                        .map_err(|_| format!("bad number `{x}` in --intrinsics"))
                })
                .collect::<Result<_, _>>()?;
            let [fx, fy, cx, cy] = v[..] else {
                return Err(format!(
                    "--intrinsics needs 4 numbers fx,fy,cx,cy, got {}",
                    v.len()
                ));
            };
            Intrinsics {
                width_px,
                height_px,
                fx_px: fx,
                fy_px: fy,
                cx_px: cx,
                cy_px: cy,
            }
        }
        None => {
            let d = Intrinsics::d415_640x480();
            Intrinsics {
                width_px,
                height_px,
                cx_px: (width_px as f64 - 1.0) / 2.0,
                cy_px: (height_px as f64 - 1.0) / 2.0,
                ..d
            }
        }
    };
    k.validate().map_err(|e| format!("--intrinsics: {e}"))?;
    Ok(k)
}

/// Writes the raw head outputs as a safetensors file with keys pos, cos, sin, width.
pub fn write_raw(path: &Path, raw: &RawOutputs) -> Result<(), String> {
    let bytes: Vec<(&str, Vec<u8>)> = [
        ("pos", &raw.pos),
        ("cos", &raw.cos),
        ("sin", &raw.sin),
        ("width", &raw.width),
    ]
    .into_iter()
    .map(|(k, v)| (k, v.iter().flat_map(|x| x.to_le_bytes()).collect()))
    .collect();
    let views = bytes
        .iter()
        .map(|(k, b)| {
            safetensors::tensor::TensorView::new(Dtype::F32, vec![INPUT_SIZE, INPUT_SIZE], b)
                .map(|v| (k.to_string(), v))
                .map_err(|e| e.to_string())
        })
        .collect::<Result<Vec<_>, _>>()?;
    safetensors::serialize_to_file(views, &None, path)
        .map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// A blue→cyan→yellow→red false colour for t ∈ [0, 1].
fn false_colour(t: f32) -> [u8; 3] {
    if !t.is_finite() {
        return [0, 0, 0];
    }
    let t = t.clamp(0.0, 1.0);
    let ramp = |x: f32| (255.0 * x.clamp(0.0, 1.0)) as u8;
    [
        ramp(1.5 - (4.0 * t - 3.0).abs()),
        ramp(1.5 - (4.0 * t - 2.0).abs()),
        ramp(1.5 - (4.0 * t - 1.0).abs()),
    ]
}

/// A map in false colour, `lo..hi` spanning the colour ramp, with the grasp at map pixel
/// (c, r) drawn: a white line of its width along its jaw axis, black finger ticks at the ends.
fn render_map(
    values: &[f32],
    size: usize,
    lo: f32,
    hi: f32,
    grasp: Option<((usize, usize), f32, f32)>,
) -> image::RgbImage {
    let mut img = image::RgbImage::new(size as u32, size as u32);
    for (i, v) in values.iter().enumerate() {
        let t = (v - lo) / (hi - lo).max(f32::EPSILON);
        img.put_pixel(
            (i % size) as u32,
            (i / size) as u32,
            image::Rgb(false_colour(t)),
        );
    }
    if let Some(((c, r), theta, width)) = grasp {
        let (dx, dy) = (theta.cos(), -theta.sin()); // jaw axis in (u, v)
        let half = (width / 2.0).max(3.0);
        let mut plot = |x: f32, y: f32, col: [u8; 3]| {
            let (x, y) = (x.round(), y.round());
            if x >= 0.0 && y >= 0.0 && (x as usize) < size && (y as usize) < size {
                img.put_pixel(x as u32, y as u32, image::Rgb(col));
            }
        };
        let steps = (2.0 * half).ceil() as i32 * 2;
        for i in 0..=steps {
            let s = -half + 2.0 * half * i as f32 / steps as f32;
            plot(c as f32 + s * dx, r as f32 + s * dy, [255, 255, 255]);
        }
        for end in [-half, half] {
            for j in -6..=6 {
                let s = j as f32;
                plot(
                    c as f32 + end * dx - s * dy,
                    r as f32 + end * dy + s * dx,
                    [0, 0, 0],
                );
            }
        }
    }
    img
}

/// Writes quality.png, angle.png and width.png into `dir`.
/// The depth the maps were computed on, Q, Φ and W side by side (each `size` px square, the
/// grasp at `best` drawn on each), as in the paper's Fig. 2 insets.
pub fn maps_strip(maps: &GraspMaps, best: Option<(usize, usize)>) -> image::RgbImage {
    let g = drawn_grasp(maps, best);
    let finite = |v: &[f32]| {
        v.iter()
            .copied()
            .filter(|x| x.is_finite())
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), x| {
                (a.min(x), b.max(x))
            })
    };
    // Depth drawn negated, so that near (the object) is bright.
    let neg_depth: Vec<f32> = maps.depth_m.iter().map(|d| -d).collect();
    let (dlo, dhi) = finite(&neg_depth);
    let (_, wmax) = finite(&maps.width_px);
    let half_pi = std::f32::consts::FRAC_PI_2;
    let n = maps.size as u32;
    let mut out = image::RgbImage::new(4 * n, n);
    for (k, (values, lo, hi)) in [
        (&neg_depth, dlo, dhi),
        (&maps.quality, 0.0, 1.0),
        (&maps.angle_rad, -half_pi, half_pi),
        (&maps.width_px, 0.0, wmax.max(1.0)),
    ]
    .into_iter()
    .enumerate()
    {
        let tile = render_map(values, maps.size, lo, hi, g);
        image::imageops::replace(&mut out, &tile, k as i64 * n as i64, 0);
    }
    out
}

/// The grasp at map pixel `best` as `render_map` draws it: pixel, angle and width.
fn drawn_grasp(
    maps: &GraspMaps,
    best: Option<(usize, usize)>,
) -> Option<((usize, usize), f32, f32)> {
    best.map(|(c, r)| {
        let i = r * maps.size + c;
        ((c, r), maps.angle_rad[i], maps.width_px[i])
    })
}

fn write_maps(dir: &Path, maps: &GraspMaps, best: Option<(usize, usize)>) -> Result<(), String> {
    let g = drawn_grasp(maps, best);
    let wmax = maps
        .width_px
        .iter()
        .copied()
        .filter(|v| v.is_finite())
        .fold(1.0f32, f32::max);
    let half_pi = std::f32::consts::FRAC_PI_2;
    for (name, values, lo, hi) in [
        ("quality.png", &maps.quality, 0.0, 1.0),
        ("angle.png", &maps.angle_rad, -half_pi, half_pi),
        ("width.png", &maps.width_px, 0.0, wmax),
    ] {
        let path = dir.join(name);
        render_map(values, maps.size, lo, hi, g)
            .save(&path)
            .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    }
    Ok(())
}

/// Runs `vsgrasp grasp-maps`.
pub fn run(args: &GraspMapsArgs) -> Result<(), String> {
    let depth = read_depth(&args.depth, args.tensor.as_deref())?;
    std::fs::create_dir_all(&args.out)
        .map_err(|e| format!("cannot create {}: {e}", args.out.display()))?;
    if args.preprocessed {
        return run_preprocessed(args, depth);
    }
    let k = parse_intrinsics(args.intrinsics.as_deref(), depth.width, depth.height)?;
    let (name, maps) = match args.synthesizer.load_ggcnn()? {
        Some(mut syn) => {
            let maps = syn.grasp_maps(&depth, &k).map_err(|e| e.to_string())?;
            if let Some(p) = &args.dump_raw {
                write_raw(p, syn.last_raw())?;
            }
            ("ggcnn", maps)
        }
        None => {
            if args.dump_raw.is_some() {
                return Err(
                    "--dump-raw needs --synthesizer ggcnn (the antipodal synthesiser has no network outputs)"
                        .into(),
                );
            }
            let mut syn = AntipodalSynthesizer::default();
            (
                "antipodal",
                syn.grasp_maps(&depth, &k).map_err(|e| e.to_string())?,
            )
        }
    };
    let grasp = maps.best_grasp(&k).map_err(|e| e.to_string())?;
    write_maps(&args.out, &maps, Some(grasp.map_px))?;
    let json =
        serde_json::json!({ "synthesizer": name, "crop": maps.crop, "grasp": grasp.to_json() });
    println!(
        "{}",
        serde_json::to_string_pretty(&json).map_err(|e| e.to_string())?
    );
    Ok(())
}

/// `--preprocessed`: the file is the network input itself; no depth in metres, so the grasp is
/// reported in map pixels only.
fn run_preprocessed(args: &GraspMapsArgs, input: DepthImage) -> Result<(), String> {
    let mut syn = args
        .synthesizer
        .load_ggcnn()?
        .ok_or("--preprocessed needs --synthesizer ggcnn")?;
    if input.width as usize != INPUT_SIZE || input.height as usize != INPUT_SIZE {
        return Err(format!(
            "a pre-processed input must be {INPUT_SIZE}x{INPUT_SIZE}, got {}x{}",
            input.width, input.height
        ));
    }
    let raw = syn.net.forward(&input.data_m).map_err(|e| e.to_string())?;
    if let Some(p) = &args.dump_raw {
        write_raw(p, &raw)?;
    }
    let n = INPUT_SIZE as u32;
    let pre = Preprocessed {
        crop: CropWindow {
            rotation_rad: 0.0,
            x0_px: 0,
            y0_px: 0,
            size_px: n,
            out_size_px: n,
        },
        input: input.data_m,
        invalid_mask: vec![0; INPUT_SIZE * INPUT_SIZE],
        depth_m: vec![f32::NAN; INPUT_SIZE * INPUT_SIZE],
    };
    let maps = postprocess(&raw, &pre, &PostprocessConfig::default()).map_err(|e| e.to_string())?;
    let (c, r) = maps.argmax_quality().ok_or("quality map is all NaN")?;
    write_maps(&args.out, &maps, Some((c, r)))?;
    let i = r * INPUT_SIZE + c;
    let json = serde_json::json!({
        "synthesizer": "ggcnn",
        "map_px": [c, r],
        "theta_rad": maps.angle_rad[i],
        "width_px": maps.width_px[i],
        "quality": maps.quality[i],
    });
    println!(
        "{}",
        serde_json::to_string_pretty(&json).map_err(|e| e.to_string())?
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn npy(shape: &str, descr: &str, data: &[f32]) -> Vec<u8> {
        let mut header =
            format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend((header.len() as u16).to_le_bytes());
        out.extend(header.as_bytes());
        out.extend(data.iter().flat_map(|v| v.to_le_bytes()));
        out
    }

    #[test]
    fn npy_reader_reads_shape_and_values_and_rejects_others() {
        let b = npy("(2, 3)", "<f4", &[1.0, 2.0, 3.0, 4.0, 5.0, f32::NAN]);
        let (w, h, d) = read_npy_f32(&b).unwrap();
        assert_eq!((w, h), (3, 2));
        assert_eq!(&d[..5], &[1.0, 2.0, 3.0, 4.0, 5.0]);
        assert!(d[5].is_nan());
        assert!(read_npy_f32(&npy("(2, 3)", "<f8", &[0.0; 3]))
            .unwrap_err()
            .contains("float32"));
        assert!(read_npy_f32(&npy("(6,)", "<f4", &[0.0; 6]))
            .unwrap_err()
            .contains("2-D"));
        assert!(read_npy_f32(b"hello world").is_err());
    }

    #[test]
    fn png_reader_converts_millimetres_and_zero_is_nan() {
        let img =
            image::ImageBuffer::<image::Luma<u16>, _>::from_raw(2, 1, vec![500u16, 0]).unwrap();
        let mut bytes = Vec::new();
        img.write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )
        .unwrap();
        let (w, h, d) = read_png_mm(&bytes).unwrap();
        assert_eq!((w, h), (2, 1));
        assert_eq!(d[0], 0.5);
        assert!(d[1].is_nan());
        let rgb = image::RgbImage::new(2, 2);
        let mut bytes = Vec::new();
        rgb.write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )
        .unwrap();
        assert!(read_png_mm(&bytes).unwrap_err().contains("16-bit"));
    }

    #[test]
    fn intrinsics_parse_and_default() {
        let k = parse_intrinsics(Some("600, 601,320,240"), 640, 480).unwrap();
        assert_eq!(
            (k.fx_px, k.fy_px, k.cx_px, k.cy_px),
            (600.0, 601.0, 320.0, 240.0)
        );
        assert!(parse_intrinsics(Some("600,601,320"), 640, 480).is_err());
        assert!(parse_intrinsics(Some("600,x,320,1"), 640, 480).is_err());
        let d = parse_intrinsics(None, 300, 300).unwrap();
        assert_eq!((d.cx_px, d.cy_px, d.fx_px), (149.5, 149.5, 615.0));
    }

    #[test]
    fn missing_depth_file_is_a_clear_error() {
        let e = read_depth(Path::new("/nonexistent/depth.png"), None).unwrap_err();
        assert!(e.contains("cannot read depth file"), "{e}");
        let e = read_depth(Path::new("Cargo.toml"), None).unwrap_err();
        assert!(e.contains("unknown depth format"), "{e}");
    }

    fn args(depth: PathBuf, out: PathBuf) -> GraspMapsArgs {
        GraspMapsArgs {
            depth,
            tensor: None,
            synthesizer: crate::sim_cli::SynthesizerArgs::antipodal(),
            intrinsics: None,
            out,
            dump_raw: None,
            preprocessed: false,
        }
    }

    #[test]
    fn run_writes_maps_for_a_png_depth_and_reports_bad_options() {
        // A 640x480 frame in millimetres: table at 500 mm, a 60 x 40 mm box top at 450 mm.
        let k = Intrinsics::d415_640x480();
        let mut mm = vec![500u16; 640 * 480];
        for v in 0..480u32 {
            for u in 0..640u32 {
                let r = k.pixel_ray(u as f64, v as f64);
                if (r.x * 0.45).abs() < 0.03 && (r.y * 0.45 + 0.02).abs() < 0.02 {
                    mm[(v * 640 + u) as usize] = 450;
                }
            }
        }
        let dir = std::env::temp_dir().join(format!("vsgrasp_cli_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let png = dir.join("depth.png");
        image::ImageBuffer::<image::Luma<u16>, _>::from_raw(640, 480, mm)
            .unwrap()
            .save(&png)
            .unwrap();
        let out = dir.join("maps");
        run(&args(png.clone(), out.clone())).unwrap();
        for f in ["quality.png", "angle.png", "width.png"] {
            let img = image::open(out.join(f)).unwrap();
            assert_eq!((img.width(), img.height()), (300, 300), "{f}");
        }
        let mut a = args(png.clone(), out.clone());
        a.dump_raw = Some(dir.join("raw.safetensors"));
        assert!(run(&a)
            .unwrap_err()
            .contains("--dump-raw needs --synthesizer ggcnn"));
        let mut a = args(png.clone(), out.clone());
        a.synthesizer.weights = Some(dir.join("missing.safetensors"));
        assert!(run(&a).unwrap_err().contains("give --synthesizer ggcnn"));
        a.synthesizer.synthesizer = crate::sim_cli::SynthesizerKind::Ggcnn;
        assert!(run(&a).unwrap_err().contains("missing.safetensors"));
        let mut a = args(png, out);
        a.preprocessed = true;
        assert!(run(&a).unwrap_err().contains("needs --synthesizer ggcnn"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
