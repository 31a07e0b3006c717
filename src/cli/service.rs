//! `serve`, `worker` and `bench`.

use super::{runtime, to_json};
use hemotwin::server::FirstAdminKey;
use std::io::IsTerminal;

/// `hemotwin serve`.
pub fn serve(config: hemotwin::server::ServeConfig) -> anyhow::Result<String> {
    hemotwin::server::init_logging(&config.worker.log_format);
    runtime()?.block_on(async {
        let first = FirstAdminKey::for_serve(&config, std::io::stdout().is_terminal());
        let running =
            hemotwin::server::start(&config, &first, hemotwin::server::termination_signal())
                .await?;
        if let Some(key) = &running.first_admin_key {
            println!("hemotwin: first start: created an admin API key, shown this once:\n{key}");
        }
        println!("hemotwin: listening on http://{}", running.addr);
        running.wait().await?;
        Ok(String::new())
    })
}

/// `hemotwin worker`.
pub fn worker(command: hemotwin::server::WorkerCommand) -> anyhow::Result<String> {
    hemotwin::server::init_logging(&command.worker.log_format);
    runtime()?.block_on(async {
        let stop = hemotwin::server::termination_signal();
        hemotwin::server::run_worker(&command, stop).await?;
        Ok(String::new())
    })
}

/// The arguments of `hemotwin bench`.
#[derive(clap::Args)]
pub struct BenchArgs {
    /// Fewer repetitions (a smoke run, not for quoting).
    #[arg(long)]
    pub quick: bool,
    /// Time the job queue's claim instead, on this new, empty store (10 000 jobs
    /// queued; they stay in that store).
    #[arg(long, value_name = "DATABASE_URL")]
    pub queue: Option<String>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// `hemotwin bench`.
pub fn bench(args: BenchArgs) -> anyhow::Result<String> {
    let BenchArgs { quick, queue, json } = args;
    if let Some(url) = queue {
        return runtime()?.block_on(async {
            let pool = hemotwin::store::connect(&url).await?;
            let timings = hemotwin::bench::queue(&pool, 10_000, 1000, 4).await?;
            if json {
                to_json(&serde_json::json!({"timings": timings}))
            } else {
                Ok(hemotwin::bench::format_report(&timings, &[]))
            }
        });
    }
    // Memory first, while the process holds little else.
    let memory = hemotwin::bench::memory();
    let timings = hemotwin::bench::run(quick);
    if json {
        to_json(&serde_json::json!({"timings": timings, "memory": memory}))
    } else {
        Ok(hemotwin::bench::format_report(&timings, &memory))
    }
}
