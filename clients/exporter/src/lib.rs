//! servod-exporter: servod's Status (and the robot driver's health) as Prometheus metrics.
//!
//! A process of its own, never in servod's loop: a watcher thread subscribes to the
//! services of one or more servod instances ([`watch`]); each scrape of `/metrics` encodes
//! the newest of each with prometheus-client ([`metrics`]); a small HTTP server
//! (tiny_http) serves it, on 127.0.0.1 unless configured otherwise ([`settings`]).
#![warn(missing_docs)]

mod families;
pub mod metrics;
pub mod settings;
pub mod watch;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use clap::Parser;

use settings::{Settings, DEFAULT_PORT};

/// The command line.
#[derive(Parser, Debug)]
#[command(
    name = "servod-exporter",
    about = "Serve servod's status and latency histograms to Prometheus",
    after_help = "Either --config FILE, or one --servod-config per servod instance (with --listen)."
)]
pub struct Args {
    /// The exporter's configuration (RON): listen address, freshness bound, instances.
    #[arg(long, conflicts_with_all = ["servod_config", "listen"])]
    pub config: Option<PathBuf>,
    /// A servod configuration to watch (its `cell` name and services); repeatable.
    #[arg(long)]
    pub servod_config: Vec<PathBuf>,
    /// With --servod-config: the driver health service of each instance, in the same order.
    #[arg(long)]
    pub driver_health: Vec<String>,
    /// With --servod-config: where to serve /metrics.
    #[arg(long)]
    pub listen: Option<SocketAddr>,
    /// Check the configuration, print what would be watched, and exit.
    #[arg(long)]
    pub check: bool,
}

/// servod-exporter's entry point: 0 after SIGTERM/SIGINT, 2 on bad input (with the reason).
pub fn main() -> ExitCode {
    let args = Args::parse();
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("servod-exporter: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn settings_of(args: &Args) -> anyhow::Result<Settings> {
    if let Some(path) = &args.config {
        return Ok(settings::load(path)?);
    }
    anyhow::ensure!(
        !args.servod_config.is_empty(),
        "nothing to watch: give --config FILE or at least one --servod-config"
    );
    anyhow::ensure!(
        args.driver_health.len() <= args.servod_config.len(),
        "{} --driver-health for {} --servod-config",
        args.driver_health.len(),
        args.servod_config.len()
    );
    let entries: Vec<_> = args
        .servod_config
        .iter()
        .enumerate()
        .map(|(k, p)| (p.clone(), args.driver_health.get(k).cloned()))
        .collect();
    let listen = args
        .listen
        .unwrap_or_else(|| SocketAddr::from(([127, 0, 0, 1], DEFAULT_PORT)));
    Ok(settings::from_arguments(listen, Duration::from_secs(1), &entries)?)
}

/// Runs the exporter until SIGTERM or SIGINT.
pub fn run(args: Args) -> anyhow::Result<()> {
    let settings = settings_of(&args)?;
    for i in &settings.instances {
        eprintln!(
            "servod-exporter: cell {:?}: status {:?}{} (from {})",
            i.cell,
            i.status_service,
            i.driver_health
                .as_ref()
                .map_or(String::new(), |h| format!(", driver health {h:?}")),
            i.servod_config.display()
        );
    }
    if args.check {
        println!(
            "configuration ok: {} instance(s), serving on {}",
            settings.instances.len(),
            settings.listen
        );
        return Ok(());
    }
    // The bus belongs to the cell's user (DESIGN.md, "Bus ownership").
    servod_ipc::bus::check_caller_owns(&servod_ipc::bus::root())?;
    let server = tiny_http::Server::http(settings.listen).map_err(|e| {
        let in_use = e
            .downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::AddrInUse);
        if in_use {
            anyhow::anyhow!(
                "cannot listen on {}: the address is in use (another exporter? choose another `listen`)",
                settings.listen
            )
        } else {
            anyhow::anyhow!("cannot listen on {}: {e}", settings.listen)
        }
    })?;
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(sig, Arc::clone(&stop))?;
    }
    let board: watch::Board = Arc::new(Mutex::new(Vec::new()));
    let instances = Arc::new(settings.instances.clone());
    let watcher = watch::spawn(&settings.instances, Arc::clone(&board), Arc::clone(&stop))?;
    let exporter = Arc::new(metrics::Exporter::new(instances, board, settings.stale_after));
    eprintln!("servod-exporter: serving http://{}/metrics", settings.listen);
    while !stop.load(Ordering::Relaxed) {
        match server.recv_timeout(Duration::from_millis(200)) {
            Ok(Some(request)) => respond(request, &exporter),
            Ok(None) => {}
            Err(e) => eprintln!("servod-exporter: a request failed: {e}"),
        }
    }
    stop.store(true, Ordering::Relaxed);
    let _ = watcher.join();
    eprintln!("servod-exporter: stopped");
    Ok(())
}

fn respond(request: tiny_http::Request, exporter: &Arc<metrics::Exporter>) {
    let header = |v: &str| tiny_http::Header::from_bytes(&b"Content-Type"[..], v.as_bytes()).expect("a valid header");
    let path = request.url().split('?').next().unwrap_or("");
    let response = match (request.method(), path) {
        (tiny_http::Method::Get, "/metrics") => match metrics::render(Arc::clone(exporter)) {
            Ok(text) => tiny_http::Response::from_string(text)
                .with_header(header(prometheus_client::encoding::prometheus_text::CONTENT_TYPE)),
            Err(_) => tiny_http::Response::from_string("encoding failed\n").with_status_code(500),
        },
        (tiny_http::Method::Get, "/") => {
            tiny_http::Response::from_string("servod-exporter: metrics at /metrics\n").with_header(header("text/plain"))
        }
        _ => tiny_http::Response::from_string("not found\n").with_status_code(404),
    };
    let _ = request.respond(response);
}
