//! `xface-train`: federated multi-grid training (`run`) and model file tools (inspect,
//! quantize, merge).
//!
//! All format logic lives in `xface-protocol`; this binary only parses arguments, reads and
//! writes files, and prints. Every failure is one line on stderr naming the file and the
//! reason, with a non-zero exit status.

use std::fs::{self, File};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, anyhow, bail};

/// `println!` that never panics: a closed stdout (`| head`) ends the output quietly.
macro_rules! outln {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($t)*);
    }};
}

/// `print!` that never panics.
#[allow(unused_macros)]
macro_rules! out {
    ($($t:tt)*) => {{
        use std::io::Write as _;
        let _ = write!(std::io::stdout(), $($t)*);
    }};
}
use clap::{Args, Parser, Subcommand, ValueEnum};
use serde_json::json;
use xface_protocol::model::aasq::{self, AasqConfig};
use xface_protocol::model::aggregate::{Rule, combine};
use xface_protocol::model::params::ParamSet;
use xface_protocol::model::{MAX_FILE_BYTES, ModelMeta, QuantModel};

#[derive(Parser)]
#[command(
    name = "xface-train",
    version,
    about = "X-FACE model tools and training"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// One variant per subcommand; `run` (federated training) gets its own variant and args struct.
#[derive(Subcommand)]
enum Command {
    /// Size, parameter count and per-layer name, shape and bit width of a model file.
    Inspect(InspectArgs),
    /// Re-quantize a model file with another scheme.
    Quantize(QuantizeArgs),
    /// Eq. 3 over model files: sum(w_i theta_i) / sum(w_i).
    Merge(MergeArgs),
    /// Federated multi-grid training: writes DIR/model.xfm, updates.csv, episodes.csv, plots.
    Run(RunArgs),
    /// Federated training of the survivor prior: writes DIR/prior.xfm and DIR/prior_rounds.csv.
    Prior(PriorArgs),
}

#[derive(Args)]
struct PriorArgs {
    /// Training scenario files (comma-separated or repeated).
    #[arg(long, required = true, value_delimiter = ',')]
    scenario: Vec<PathBuf>,
    /// Output directory (created if missing).
    #[arg(long)]
    out: PathBuf,
    /// Sites (teams) training in parallel.
    #[arg(long, default_value_t = 4)]
    sites: usize,
    /// Federated rounds.
    #[arg(long, default_value_t = 5)]
    rounds: usize,
    /// Missions per site and round.
    #[arg(long, default_value_t = 6)]
    missions: usize,
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

fn prior(args: &PriorArgs) -> Result<()> {
    use xface_lab::train::prior_fit::{PriorTrainConfig, train_prior};
    if args.sites == 0 || args.missions == 0 {
        bail!("--sites and --missions must be at least 1");
    }
    let cfg = PriorTrainConfig {
        scenarios: args.scenario.clone(),
        sites: args.sites,
        rounds: args.rounds,
        missions: args.missions,
        seed: args.seed,
        ..PriorTrainConfig::default()
    };
    std::fs::create_dir_all(&args.out).with_context(|| format!("{}", args.out.display()))?;
    let mut csv = String::from(
        "round,log_likelihood,labelled_cells,survivors_labelled,upload_bytes,weights\n",
    );
    let out = train_prior(&cfg, |r| {
        eprintln!(
            "round {}: log-likelihood {:.4} over {} labelled cells ({} survivors), uploads {} B, weights {:?}",
            r.round,
            r.log_likelihood,
            r.labelled_cells,
            r.survivors_labelled,
            r.upload_bytes,
            r.weights
                .iter()
                .map(|w| (w * 100.0).round() / 100.0)
                .collect::<Vec<_>>()
        );
        let w: Vec<String> = r.weights.iter().map(|w| format!("{w:.4}")).collect();
        csv.push_str(&format!(
            "{},{:.6},{},{},{},{}\n",
            r.round,
            r.log_likelihood,
            r.labelled_cells,
            r.survivors_labelled,
            r.upload_bytes,
            w.join(" ")
        ));
    })?;
    let path = args.out.join("prior.xfm");
    std::fs::write(&path, &out.model_bytes).with_context(|| format!("{}", path.display()))?;
    let rounds_csv = args.out.join("prior_rounds.csv");
    std::fs::write(&rounds_csv, csv).with_context(|| format!("{}", rounds_csv.display()))?;
    outln!(
        "prior: {} ({} bytes, version {}) in {:.0} s; weights {}",
        path.display(),
        out.model_bytes.len(),
        out.model.version,
        out.wall_s,
        xface_protocol::picture::belief::FEATURE_NAMES
            .iter()
            .zip(out.model.weights)
            .map(|(n, w)| format!("{n} {w:.3}"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    Ok(())
}

#[derive(Args)]
struct RunArgs {
    /// Training configuration (TOML), e.g. scenarios/train/default.toml.
    #[arg(long)]
    config: PathBuf,
    /// Output directory (created if missing).
    #[arg(long)]
    out: PathBuf,
    /// Override the configuration's episode count.
    #[arg(long)]
    episodes: Option<u32>,
    /// Override the configuration's seed.
    #[arg(long)]
    seed: Option<u64>,
}

fn run(args: &RunArgs) -> Result<()> {
    use indicatif::{ProgressBar, ProgressStyle};
    use xface_lab::train::{config::TrainConfig, run as train};
    let mut cfg = TrainConfig::load(&args.config)?;
    if let Some(e) = args.episodes {
        cfg.episodes = e.max(1);
    }
    if let Some(s) = args.seed {
        cfg.seed = s;
    }
    let bar = ProgressBar::new(u64::from(cfg.episodes)).with_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] episode {pos}/{len}, eta {eta} {msg}",
        )?
        .progress_chars("=> "),
    );
    let output = train::train(&cfg, |e| {
        bar.set_message(format!(
            "{} found {}/{} audc {:.3}",
            e.scenario, e.survivors_found, e.survivors_total, e.audc
        ));
        bar.inc(1);
    })
    .map_err(|e| anyhow!("{}: {e}", args.config.display()))?;
    bar.finish_and_clear();
    train::write_outputs(&output, &args.out).with_context(|| format!("{}", args.out.display()))?;
    let plots = xface_lab::train::plots::write(&output, &args.out)
        .with_context(|| format!("{}: plots", args.out.display()))?;
    outln!(
        "trained {} episodes in {:.0} s: {} rounds ({} merged), {} uploads and {} downloads lost, {} bytes uploaded",
        output.episodes.len(),
        output.wall_s,
        output.rounds,
        output.merged_rounds,
        output.uploads_lost,
        output.downloads_lost,
        output.upload_bytes
    );
    outln!(
        "model: {} ({} bytes, {} params)",
        args.out.join("model.xfm").display(),
        output.model_bytes.len(),
        output.model.param_count()
    );
    for p in plots {
        outln!("plot: {}", p.display());
    }
    Ok(())
}

#[derive(Args)]
struct InspectArgs {
    /// The `.xfm` file.
    model: PathBuf,
    /// One JSON object on stdout: {"bytes", "params", "layers": [{"name", "shape", "bits"}]}.
    #[arg(long)]
    json: bool,
    /// Also print each layer's dequantized values.
    #[arg(long)]
    weights: bool,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum Scheme {
    /// Eq. 4 per-layer widths (sigmas from the file's metadata, else from weight std).
    Aasq,
    /// 8 bits everywhere.
    Uniform8,
    /// Raw f32, lossless.
    F32,
}

#[derive(Args)]
struct AasqArgs {
    /// AASQ smallest width (Eq. 4 b_min).
    #[arg(long, default_value_t = 4)]
    b_min: u8,
    /// AASQ largest width (Eq. 4 b_max).
    #[arg(long, default_value_t = 8)]
    b_max: u8,
    /// AASQ sensitivity exponent (Eq. 4 p).
    #[arg(long, default_value_t = 0.5)]
    p: f64,
}

impl AasqArgs {
    fn config(&self) -> AasqConfig {
        AasqConfig {
            b_min: self.b_min,
            b_max: self.b_max,
            p: self.p,
            ..AasqConfig::default()
        }
    }
}

#[derive(Args)]
struct QuantizeArgs {
    #[arg(long, value_enum)]
    scheme: Scheme,
    /// Input model file.
    input: PathBuf,
    /// Output model file.
    output: PathBuf,
    #[command(flatten)]
    aasq: AasqArgs,
}

#[derive(Args)]
struct MergeArgs {
    /// Output model file.
    #[arg(long)]
    out: PathBuf,
    /// Inputs as PATH:WEIGHT (weight finite, >= 0; the last `:` separates them).
    #[arg(required = true, value_parser = parse_weighted)]
    inputs: Vec<(PathBuf, f64)>,
    /// Output scheme (default: the first input's scheme, f32 if unknown).
    #[arg(long, value_enum)]
    scheme: Option<Scheme>,
    #[command(flatten)]
    aasq: AasqArgs,
}

fn parse_weighted(s: &str) -> Result<(PathBuf, f64), String> {
    let (path, w) = s
        .rsplit_once(':')
        .ok_or_else(|| format!("`{s}`: expected PATH:WEIGHT"))?;
    let weight: f64 = w
        .parse()
        .map_err(|_| format!("`{s}`: weight `{w}` is not a number"))?;
    if path.is_empty() || !weight.is_finite() || weight < 0.0 {
        return Err(format!("`{s}`: need a path and a finite weight >= 0"));
    }
    Ok((PathBuf::from(path), weight))
}

/// Reads and decodes a model file, refusing oversized files before reading them.
fn read_model(path: &Path) -> Result<(QuantModel, usize)> {
    let name = path.display();
    let file = File::open(path).with_context(|| format!("{name}"))?;
    let mut bytes = Vec::new();
    // Read at most one byte past the cap so an oversized file is refused without loading it.
    file.take(MAX_FILE_BYTES as u64 + 1)
        .read_to_end(&mut bytes)
        .with_context(|| format!("{name}"))?;
    let model = QuantModel::from_bytes(&bytes, None).map_err(|e| anyhow!("{name}: {e}"))?;
    Ok((model, bytes.len()))
}

fn dequantize(model: &QuantModel, path: &Path) -> Result<ParamSet> {
    model
        .dequantize()
        .map_err(|e| anyhow!("{}: {e}", path.display()))
}

/// Writes through a temporary sibling and a rename, so a failed write leaves no half file.
fn write_model(path: &Path, model: &QuantModel) -> Result<usize> {
    let bytes = model
        .to_bytes()
        .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    fs::write(&tmp, &bytes).with_context(|| format!("{}", tmp.display()))?;
    fs::rename(&tmp, path).with_context(|| format!("{}", path.display()))?;
    Ok(bytes.len())
}

fn scheme_of(meta: &ModelMeta) -> Scheme {
    match meta.scheme.as_str() {
        "aasq" => Scheme::Aasq,
        "uniform8" => Scheme::Uniform8,
        _ => Scheme::F32,
    }
}

/// Quantizes with `scheme`. For AASQ the sigmas come from `sigmas` when they cover every
/// layer (the file's recorded ones), else from the weight-std fallback.
fn requantize(
    params: &ParamSet,
    scheme: Scheme,
    sigmas: &[(String, f32)],
    cfg: &AasqConfig,
    meta: ModelMeta,
) -> Result<QuantModel> {
    let m = match scheme {
        Scheme::F32 => QuantModel::f32(params, meta),
        Scheme::Uniform8 => QuantModel::uniform8(params, meta),
        Scheme::Aasq => {
            let layers = aasq::layers(&params.arch);
            let covered = layers.iter().all(|l| sigmas.iter().any(|(n, _)| n == l));
            let sigmas = if covered {
                sigmas.to_vec()
            } else {
                aasq::sigmas_from_weights(params)
            };
            aasq::quantize(params, &sigmas, cfg, meta)
        }
    };
    m.map_err(|e| anyhow!("{e}"))
}

fn inspect(args: &InspectArgs) -> Result<()> {
    let (model, size) = read_model(&args.model)?;
    let params = if args.weights {
        Some(dequantize(&model, &args.model)?)
    } else {
        None
    };
    if args.json {
        let layers: Vec<_> = model
            .arch
            .tensors
            .iter()
            .zip(&model.tensors)
            .enumerate()
            .map(|(i, (spec, t))| {
                let mut l = json!({"name": spec.name, "shape": spec.shape, "bits": t.bits()});
                if let Some(p) = &params {
                    l["values"] = json!(p.values[i]);
                }
                l
            })
            .collect();
        let out = json!({
            "bytes": size,
            "params": model.param_count(),
            "scheme": model.meta.scheme,
            "model_version": model.meta.model_version,
            "created_by": model.meta.created_by,
            "layers": layers,
        });
        outln!("{out}");
        return Ok(());
    }
    outln!(
        "{}: {size} bytes, {} params, scheme {:?}, model version {}, created by {:?}",
        args.model.display(),
        model.param_count(),
        model.meta.scheme,
        model.meta.model_version,
        model.meta.created_by
    );
    for (i, (spec, t)) in model.arch.tensors.iter().zip(&model.tensors).enumerate() {
        outln!(
            "  {:<24} {:<12} {:>2} bits",
            spec.name,
            format!("{:?}", spec.shape),
            t.bits()
        );
        if let Some(p) = &params {
            outln!("    {:?}", p.values[i]);
        }
    }
    Ok(())
}

fn quantize(args: &QuantizeArgs) -> Result<()> {
    let (model, _) = read_model(&args.input)?;
    let params = dequantize(&model, &args.input)?;
    // Keep the learner's recorded sigmas through any scheme, so f32 -> aasq reproduces the
    // bit allocation the learner chose.
    let meta = ModelMeta {
        model_version: model.meta.model_version,
        created_by: "xface-train quantize".into(),
        layer_sigmas: model.meta.layer_sigmas.clone(),
        ..ModelMeta::default()
    };
    let out = requantize(
        &params,
        args.scheme,
        &model.meta.layer_sigmas,
        &args.aasq.config(),
        meta,
    )
    .with_context(|| format!("{}", args.input.display()))?;
    let n = write_model(&args.output, &out)?;
    outln!("{}: {n} bytes ({})", args.output.display(), out.meta.scheme);
    Ok(())
}

fn merge(args: &MergeArgs) -> Result<()> {
    let mut loaded: Vec<(PathBuf, ParamSet, f64, ModelMeta)> =
        Vec::with_capacity(args.inputs.len());
    for (path, w) in &args.inputs {
        let (model, _) = read_model(path)?;
        let params = dequantize(&model, path)?;
        if let Some((first_path, first, _, _)) = loaded.first() {
            xface_protocol::model::check_arch(&first.arch, &params.arch).map_err(|e| {
                anyhow!(
                    "{}: architecture differs from {}: {e}",
                    path.display(),
                    first_path.display()
                )
            })?;
        }
        loaded.push((path.clone(), params, *w, model.meta));
    }
    let members: Vec<(&ParamSet, f64)> = loaded.iter().map(|(_, p, w, _)| (p, *w)).collect();
    let merged = combine(&members, Rule::WeightedMean).map_err(|e| anyhow!("merge: {e}"))?;
    let Some((_, _, _, first_meta)) = loaded.first() else {
        bail!("merge: no inputs");
    };
    let scheme = args.scheme.unwrap_or_else(|| scheme_of(first_meta));
    // AASQ: the weighted mean of the inputs' recorded sigmas, when every input has them.
    let total: f64 = loaded.iter().map(|(_, _, w, _)| w).sum();
    let sigmas: Vec<(String, f32)> = first_meta
        .layer_sigmas
        .iter()
        .filter_map(|(layer, _)| {
            let mut acc = 0.0f64;
            for (_, _, w, meta) in &loaded {
                let s = meta.layer_sigmas.iter().find(|(n, _)| n == layer)?.1;
                acc += w * s as f64;
            }
            Some((layer.clone(), (acc / total) as f32))
        })
        .collect();
    let meta = ModelMeta {
        model_version: loaded
            .iter()
            .map(|(_, _, _, m)| m.model_version)
            .max()
            .unwrap_or(0)
            .saturating_add(1),
        created_by: "xface-train merge".into(),
        ..ModelMeta::default()
    };
    let out = requantize(&merged, scheme, &sigmas, &args.aasq.config(), meta)
        .with_context(|| format!("{}", args.out.display()))?;
    let n = write_model(&args.out, &out)?;
    outln!(
        "{}: {n} bytes ({}), merged {} models",
        args.out.display(),
        out.meta.scheme,
        loaded.len()
    );
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Inspect(a) => inspect(a),
        Command::Quantize(a) => quantize(a),
        Command::Merge(a) => merge(a),
        Command::Run(a) => run(a),
        Command::Prior(a) => prior(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!(
                "xface-train: {}",
                xface_protocol::errors::one_line(e.as_ref())
            );
            ExitCode::FAILURE
        }
    }
}
