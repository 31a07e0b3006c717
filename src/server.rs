//! Start-up of the service: configuration → database (created and migrated) → re-queue
//! interrupted jobs (SQLite) → first admin key → fit worker → HTTP server, and graceful
//! shutdown; and of a worker process without HTTP ([`run_worker`]).

use crate::api::{self, ApiConfig, AppState};
use crate::fit::estimate::EstimationOptions;
use crate::jobs::Worker;
use crate::jobs::queue::JOBS_CHANNEL;
use crate::store;
use anyhow::Context;
use sqlx::AnyPool;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{Notify, watch};
use tokio::task::JoinHandle;

/// How the service runs. Every flag also reads an environment variable.
#[derive(clap::Args, Clone, Debug)]
pub struct ServeConfig {
    /// Address to listen on.
    #[arg(long, env = "HEMOTWIN_ADDR", default_value = "127.0.0.1:8080")]
    pub addr: SocketAddr,
    /// Most queued jobs; further uploads get 503 with Retry-After.
    #[arg(long, env = "HEMOTWIN_QUEUE_LIMIT", default_value_t = 1000)]
    pub queue_limit: i64,
    /// Largest request body, bytes.
    #[arg(long, env = "HEMOTWIN_BODY_LIMIT", default_value_t = 8 * 1024 * 1024)]
    pub body_limit: usize,
    /// Serve the API without running jobs (they wait in the queue for a process that
    /// runs them: `hemotwin worker`); such a process does not re-queue interrupted jobs
    /// at start either.
    #[arg(long, env = "HEMOTWIN_NO_WORKER")]
    pub no_worker: bool,
    /// Sustained writes (POST, PATCH, DELETE) per second one API key may send; past it
    /// (after a burst of twice as many, at least 1) they get 429 with Retry-After.
    #[arg(long, env = "HEMOTWIN_WRITE_RATE", default_value_t = 10.0)]
    pub write_rate: f64,
    /// On the first start with an empty database, write the admin key created then to
    /// this new file (mode 0600; refused if it exists) instead of printing it. Without
    /// it the key is printed only when standard output is a terminal, never into a log.
    #[arg(long, env = "HEMOTWIN_ADMIN_KEY_FILE", value_name = "PATH")]
    pub admin_key_file: Option<PathBuf>,
    /// Days the audit trail keeps an entry (checked at start and hourly); the default,
    /// six years, is the retention HIPAA asks of such records.
    #[arg(long, env = "HEMOTWIN_AUDIT_RETENTION_DAYS", default_value_t = 2190,
          value_parser = clap::value_parser!(u32).range(1..))]
    pub audit_retention_days: u32,
    /// How webhook deliveries are made.
    #[command(flatten)]
    pub webhooks: WebhookConfig,
    /// The store and the job settings, shared with `hemotwin worker`.
    #[command(flatten)]
    pub worker: WorkerConfig,
}

/// How `hemotwin serve` delivers webhooks (docs/operations.md, "Webhooks"). Every API
/// process delivers; on PostgreSQL each delivery is claimed by one of them.
#[derive(clap::Args, Clone, Debug)]
pub struct WebhookConfig {
    /// Allow receivers at private, loopback, link-local and other non-public addresses
    /// (a receiver inside the deployment's own network); refused by default.
    #[arg(long, env = "HEMOTWIN_WEBHOOK_ALLOW_PRIVATE")]
    pub webhook_allow_private: bool,
    /// Longest wait for a receiver's answer, s.
    #[arg(long, env = "HEMOTWIN_WEBHOOK_TIMEOUT", default_value_t = 10.0,
          value_parser = positive_seconds)]
    pub webhook_timeout: f64,
    /// Delay before the first retry of a delivery, s; each later delay is five times
    /// longer (at most 4 h), with ±25 % jitter.
    #[arg(long, env = "HEMOTWIN_WEBHOOK_RETRY_BASE", default_value_t = 5.0,
          value_parser = positive_seconds)]
    pub webhook_retry_base: f64,
    /// How long a delivery is tried after its event, s (24 h); then it is failed.
    #[arg(long, env = "HEMOTWIN_WEBHOOK_RETRY_WINDOW", default_value_t = 86400.0,
          value_parser = positive_seconds)]
    pub webhook_retry_window: f64,
}

impl Default for WebhookConfig {
    fn default() -> Self {
        WebhookConfig {
            webhook_allow_private: false,
            webhook_timeout: 10.0,
            webhook_retry_base: 5.0,
            webhook_retry_window: 86400.0,
        }
    }
}

impl WebhookConfig {
    fn delivery(&self) -> crate::webhooks::deliver::DeliveryConfig {
        crate::webhooks::deliver::DeliveryConfig {
            allow_private: self.webhook_allow_private,
            timeout: Duration::from_secs_f64(self.webhook_timeout),
            retry_base_s: self.webhook_retry_base,
            window_s: self.webhook_retry_window,
        }
    }
}

/// A number of seconds, finite and above 0.
fn positive_seconds(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(s) if s.is_finite() && s > 0.0 && s < 1e9 => Ok(s),
        _ => Err(format!("expected seconds above 0, got `{text}`")),
    }
}

/// What a process that runs jobs needs: `hemotwin worker`, and `hemotwin serve` (which
/// runs one in-process unless `--no-worker`).
#[derive(clap::Args, Clone, Debug)]
pub struct WorkerConfig {
    /// Database URL: `sqlite://FILE` (created if missing; the embedded default) or
    /// `postgres://USER:PASSWORD@HOST:PORT/DB` (an existing database, shared by every
    /// API and worker process of a deployment). Migrated at start either way.
    #[arg(
        long,
        env = "HEMOTWIN_DATABASE_URL",
        default_value = "sqlite://hemotwin.db"
    )]
    pub database_url: String,
    /// Threads of the fit pool (default: one per core).
    #[arg(long, env = "HEMOTWIN_WORKER_THREADS")]
    pub worker_threads: Option<usize>,
    /// Log format: `text` or `json`.
    #[arg(long, env = "HEMOTWIN_LOG_FORMAT", default_value = "text", value_parser = ["text", "json"])]
    pub log_format: String,
    /// Attempts a job gets before it fails (a job claimed this often without finishing
    /// stopped the process each time).
    #[arg(long, env = "HEMOTWIN_MAX_ATTEMPTS", default_value_t = 3)]
    pub max_attempts: i64,
    /// Wall-clock limit of one job, s; it fails with the reason after that.
    #[arg(long, env = "HEMOTWIN_JOB_TIME_LIMIT", default_value_t = 600.0)]
    pub job_time_limit: f64,
    /// How long a worker's claim on a running job lasts, s, renewed every third of it;
    /// a job whose lease expired goes back to the queue at the next claim of any worker.
    #[arg(long, env = "HEMOTWIN_JOB_LEASE", default_value_t = 60.0)]
    pub job_lease: f64,
}

impl WorkerConfig {
    /// The worker these settings describe, on `pool`.
    fn worker(
        &self,
        pool: AnyPool,
        wake: Arc<Notify>,
        metrics: Arc<crate::metrics::Metrics>,
    ) -> anyhow::Result<Worker> {
        let threads = rayon::ThreadPoolBuilder::new()
            .num_threads(self.worker_threads.unwrap_or(0))
            .thread_name(|i| format!("hemotwin-fit-{i}"))
            .build()
            .context("cannot start the fit thread pool")?;
        Ok(Worker {
            pool,
            threads: Arc::new(threads),
            wake,
            metrics,
            name: format!("{}-{}", host_name(), std::process::id()),
            options: EstimationOptions::default(),
            max_attempts: self.max_attempts.max(1),
            time_limit: Duration::try_from_secs_f64(self.job_time_limit.max(0.0))
                .unwrap_or(Duration::MAX),
            lease: Duration::try_from_secs_f64(self.job_lease)
                .ok()
                .filter(|d| !d.is_zero())
                .unwrap_or(Duration::from_secs(60)),
        })
    }
}

/// This machine's name (for the `locked_by` of its jobs), or `worker` if unknown.
fn host_name() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .map(|name| name.trim().to_string())
        .filter(|name| !name.is_empty())
        .unwrap_or_else(|| "worker".to_string())
}

/// Open and migrate the store, give older fits their tracking view, and, on a SQLite
/// store that this process runs jobs on (or `delivers` webhooks from), put back the
/// jobs (or the deliveries) the last process left running. On a shared PostgreSQL
/// store other processes run them too; their leases say when they are lost.
async fn open_store(
    config: &WorkerConfig,
    runs_jobs: bool,
    delivers: bool,
) -> anyhow::Result<AnyPool> {
    let pool = store::connect(&config.database_url).await?;
    track_older_fits(&pool).await?;
    if delivers && store::Dialect::of(&pool) == store::Dialect::Sqlite {
        // The one process of a SQLite store: no webhook attempt can still be running.
        let released = store::webhooks::release_all(&pool).await?;
        if released > 0 {
            tracing::info!(
                released,
                "webhook deliveries interrupted by the last stop are due again"
            );
        }
    }
    if runs_jobs && store::Dialect::of(&pool) == store::Dialect::Sqlite {
        let requeued = crate::jobs::queue::requeue_running(&pool).await?;
        if requeued > 0 {
            tracing::info!(
                requeued,
                "jobs interrupted by the last shutdown are queued again"
            );
        }
    }
    Ok(pool)
}

/// Wake `wake` whenever a job is queued in the PostgreSQL store at `url` (`LISTEN` on
/// [`JOBS_CHANNEL`]), reconnecting after a lost connection; the worker's polling
/// stays the fallback, so a missed notification only delays a job by one poll.
async fn wake_on_notify(url: String, wake: Arc<Notify>) {
    loop {
        match sqlx::postgres::PgListener::connect(&url).await {
            Ok(mut listener) => match listener.listen(JOBS_CHANNEL).await {
                Ok(()) => loop {
                    match listener.recv().await {
                        Ok(_) => wake.notify_one(),
                        Err(e) => {
                            tracing::warn!(error = %e, "job notifications lost; polling");
                            break;
                        }
                    }
                },
                Err(e) => tracing::warn!(error = %e, "cannot listen for jobs; polling"),
            },
            Err(e) => tracing::warn!(error = %e, "cannot listen for jobs; polling"),
        }
        tokio::time::sleep(Duration::from_secs(1)).await;
    }
}

/// Start `worker`'s loop (and, on PostgreSQL, its notification listener) until
/// `shutdown` turns true.
fn spawn_worker(worker: Worker, url: &str, shutdown: watch::Receiver<bool>) -> JoinHandle<()> {
    if store::Dialect::of_url(url) == store::Dialect::Postgres {
        let listener = tokio::spawn(wake_on_notify(url.to_string(), worker.wake.clone()));
        tokio::spawn(async move {
            worker.run(shutdown).await;
            listener.abort();
        })
    } else {
        tokio::spawn(worker.run(shutdown))
    }
}

/// `hemotwin worker`: run jobs without serving the API.
#[derive(clap::Args, Clone, Debug)]
pub struct WorkerCommand {
    /// Serve this process's `/metrics` (job run times, outcomes, fits, lease renewals
    /// and expiries) and `/healthz` on this address; off by default.
    #[arg(long, env = "HEMOTWIN_METRICS_ADDR")]
    pub metrics_addr: Option<SocketAddr>,
    /// The store and the job settings.
    #[command(flatten)]
    pub worker: WorkerConfig,
}

/// Run jobs without serving the API (`hemotwin worker`) until `stop` resolves; a job
/// running then is stopped and handed back to the queue.
pub async fn run_worker(
    command: &WorkerCommand,
    stop: impl std::future::Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    let config = &command.worker;
    let pool = open_store(config, true, false).await?;
    let metrics = Arc::new(crate::metrics::Metrics::default());
    let worker = config.worker(pool.clone(), Arc::new(Notify::new()), metrics.clone())?;
    tracing::info!(name = %worker.name, "hemotwin worker running jobs");
    let (shutdown, shutdown_rx) = watch::channel(false);
    if let Some(addr) = command.metrics_addr {
        let listener = tokio::net::TcpListener::bind(addr)
            .await
            .with_context(|| format!("cannot listen on {addr}"))?;
        let addr = listener.local_addr()?;
        tracing::info!(%addr, "worker metrics on /metrics");
        let router = axum::Router::new()
            .route("/healthz", axum::routing::get(|| async { "ok\n" }))
            .route(
                "/metrics",
                axum::routing::get(move || {
                    let (pool, metrics) = (pool.clone(), metrics.clone());
                    async move { api::meta::render_metrics(&pool, &metrics).await }
                }),
            );
        let mut stopped = shutdown_rx.clone();
        tokio::spawn(async move {
            let served = axum::serve(listener, router)
                .with_graceful_shutdown(async move {
                    let _ = stopped.wait_for(|stopped| *stopped).await;
                })
                .await;
            if let Err(e) = served {
                tracing::error!(error = %e, "worker metrics server stopped");
            }
        });
    }
    let running = spawn_worker(worker, &config.database_url, shutdown_rx);
    stop.await;
    let _ = shutdown.send(true);
    running.await.context("worker task")
}

/// Where the admin key created at the first start (an empty database) goes. The key is
/// shown once, only to whoever started the service: a file of theirs or their terminal,
/// never a log stream (`docs/operations.md`, "Keys").
#[derive(Clone, Debug, PartialEq)]
pub enum FirstAdminKey {
    /// Returned in [`Running::first_admin_key`], for the caller to show.
    Returned,
    /// Written to this new file, mode 0600, before the key is stored: a key is never
    /// stored that nobody was given.
    File(PathBuf),
    /// Not created: `hemotwin apikey create --role admin` makes one.
    NotCreated,
}

impl FirstAdminKey {
    /// `hemotwin serve`'s choice: the file of `--admin-key-file`, else the terminal when
    /// standard output is one, else none.
    pub fn for_serve(config: &ServeConfig, stdout_is_terminal: bool) -> FirstAdminKey {
        match (&config.admin_key_file, stdout_is_terminal) {
            (Some(path), _) => FirstAdminKey::File(path.clone()),
            (None, true) => FirstAdminKey::Returned,
            (None, false) => FirstAdminKey::NotCreated,
        }
    }
}

/// The first admin key of an empty database, delivered as `first` says; the key given
/// back is the one to show (only with [`FirstAdminKey::Returned`]).
async fn first_admin_key(pool: &AnyPool, first: &FirstAdminKey) -> anyhow::Result<Option<String>> {
    let label = "created at first start";
    match first {
        FirstAdminKey::Returned => {
            Ok(store::keys::create_first_admin(pool, label, |_| anyhow::Ok(())).await?)
        }
        FirstAdminKey::File(path) => {
            let mut written = false;
            let created = store::keys::create_first_admin(pool, label, |key| {
                write_key_file(path, key)
                    .with_context(|| format!("cannot write the admin key to {}", path.display()))?;
                written = true;
                anyhow::Ok(())
            })
            .await;
            match created {
                Ok(key) => {
                    if key.is_some() {
                        tracing::info!(path = %path.display(), "first start: admin key written");
                    }
                    Ok(None)
                }
                Err(e) => {
                    // The key was not stored, so the file written for it is void.
                    if written {
                        let _ = std::fs::remove_file(path);
                    }
                    Err(e)
                }
            }
        }
        FirstAdminKey::NotCreated => {
            if !store::keys::any_exist(pool).await? {
                tracing::warn!(
                    "no API key exists and none was created: standard output is not a \
                     terminal; start with --admin-key-file PATH or run \
                     `hemotwin apikey create --role admin`"
                );
            }
            Ok(None)
        }
    }
}

/// Write `key` and a newline to the new file `path`, readable and writable by its owner
/// only (mode 0600 where the platform has modes), and flush it to disk.
fn write_key_file(path: &Path, key: &str) -> std::io::Result<()> {
    use std::io::Write;
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    std::os::unix::fs::OpenOptionsExt::mode(&mut options, 0o600);
    let mut file = options.open(path)?;
    writeln!(file, "{key}")?;
    file.sync_all()
}

/// A started service.
pub struct Running {
    /// The address actually bound (useful with port 0).
    pub addr: SocketAddr,
    /// The admin key created at this first start, with [`FirstAdminKey::Returned`].
    pub first_admin_key: Option<String>,
    shutdown: watch::Sender<bool>,
    server: JoinHandle<anyhow::Result<()>>,
    worker: JoinHandle<()>,
    jobs: Worker,
}

impl Running {
    /// Run every queued job to its end now, one after the other, and return how many ran
    /// ([`Worker::drain`]); with `--no-worker` this is the only way jobs run in-process.
    pub async fn drain(&self) -> anyhow::Result<usize> {
        self.jobs.drain().await
    }

    /// Stop accepting requests, stop the worker (a running job goes back to the queue)
    /// and wait for both.
    pub async fn shutdown(self) -> anyhow::Result<()> {
        let _ = self.shutdown.send(true);
        self.worker.await.context("worker task")?;
        self.server.await.context("server task")?
    }

    /// Wait until the server ends (after a shutdown signal).
    pub async fn wait(self) -> anyhow::Result<()> {
        let Running {
            shutdown,
            server,
            worker,
            ..
        } = self;
        let result = server.await.context("server task")?;
        let _ = shutdown.send(true);
        worker.await.context("worker task")?;
        result
    }
}

/// Start the service, the first admin key of an empty database delivered as `first`
/// says; it runs until [`Running::shutdown`] or `stop` resolves.
pub async fn start(
    config: &ServeConfig,
    first: &FirstAdminKey,
    stop: impl std::future::Future<Output = ()> + Send + 'static,
) -> anyhow::Result<Running> {
    let pool = open_store(&config.worker, !config.no_worker, true).await?;
    let first_admin_key = first_admin_key(&pool, first).await?;
    let wake = Arc::new(Notify::new());
    let metrics = Arc::new(crate::metrics::Metrics::default());
    let worker = config
        .worker
        .worker(pool.clone(), wake.clone(), metrics.clone())?;
    let fits_per_job = worker.options.scheme.fits() as i64;
    let (shutdown, shutdown_rx) = watch::channel(false);
    let jobs = worker.clone();
    let worker = if config.no_worker {
        tokio::spawn(async {})
    } else {
        spawn_worker(worker, &config.worker.database_url, shutdown_rx.clone())
    };
    let deliveries = tokio::spawn(
        crate::webhooks::deliver::Deliverer::new(
            pool.clone(),
            config.webhooks.delivery(),
            format!("{}-{}", host_name(), std::process::id()),
            metrics.clone(),
        )?
        .run(shutdown_rx.clone()),
    );
    let (close_audit, audit_closed) = watch::channel(false);
    let (audit, audit_writer) =
        crate::api::audit::AuditLog::spawn(pool.clone(), config.audit_retention_days, audit_closed);
    let state = AppState {
        views: Arc::new(crate::api::view_cache::ViewCache::new(VIEW_CACHE_BYTES)),
        audit,
        pool,
        config: Arc::new(ApiConfig {
            body_limit: config.body_limit,
            queue_limit: config.queue_limit,
            fits_per_job,
            write_rate: if config.write_rate.is_finite() && config.write_rate > 0.0 {
                config.write_rate
            } else {
                10.0
            },
            write_burst: (2.0 * config.write_rate).clamp(1.0, 1e9),
            webhook_allow_private: config.webhooks.webhook_allow_private,
        }),
        wake,
        metrics,
        key_uses: Arc::default(),
        write_buckets: Arc::default(),
    };
    let listener = tokio::net::TcpListener::bind(config.addr)
        .await
        .with_context(|| format!("cannot listen on {}", config.addr))?;
    let addr = listener.local_addr()?;
    let mut server_stop = shutdown_rx;
    let stop_sender = shutdown.clone();
    tokio::spawn(async move {
        stop.await;
        let _ = stop_sender.send(true);
    });
    let server = tokio::spawn(async move {
        let served = axum::serve(listener, api::router(state))
            .with_graceful_shutdown(async move {
                let _ = server_stop.wait_for(|stopped| *stopped).await;
            })
            .await
            .context("server error");
        // Every request has been answered: the audit writer commits what is left.
        let _ = close_audit.send(true);
        deliveries.await.context("webhook deliveries")?;
        audit_writer.await.context("audit writer")?;
        served
    });
    tracing::info!(%addr, "hemotwin listening");
    Ok(Running {
        addr,
        first_admin_key,
        shutdown,
        server,
        worker,
        jobs,
    })
}

/// SIGTERM or Ctrl-C.
pub async fn termination_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {}
        _ = term => {}
    }
}

/// Set up logging: `text` for people, `json` for collectors; `RUST_LOG` filters.
pub fn init_logging(format: &str) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,sqlx=warn"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    if format == "json" {
        builder.json().init();
    } else {
        builder.init();
    }
}

/// Size of the cache of rendered tracking views (history, changes, trend.svg), bytes:
/// ~250 participants' full set of views of 20 visits × 2 models.
pub const VIEW_CACHE_BYTES: usize = 64 << 20;

/// Give fits stored before migration 0008 their tracking view (once; later starts find
/// none). A report that cannot be read is logged and left out of the tracking views.
async fn track_older_fits(pool: &AnyPool) -> anyhow::Result<()> {
    use crate::analysis::tracking::TrackedFit;
    let mut after = 0;
    loop {
        let batch = store::fits::untracked(pool, after, 200).await?;
        if batch.is_empty() {
            return Ok(());
        }
        for (id, report) in batch {
            after = id;
            match report {
                Ok(report) => {
                    let tracking = serde_json::to_string(&TrackedFit::new(&report))?;
                    store::fits::set_tracking(pool, id, &tracking).await?;
                }
                Err(e) => {
                    tracing::error!(fit = id, error = %e, "stored fit unreadable; left out of tracking");
                }
            }
        }
    }
}
