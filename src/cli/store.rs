//! `apikey`, `cohort`, `export` and `import`: a store, without a server.

use super::{Model, runtime, sqlite_file};
use anyhow::Context;
use hemotwin::model::{Circulation, ParamName};
use std::path::PathBuf;

/// What `hemotwin apikey` does.
#[derive(clap::Subcommand)]
pub enum ApikeyAction {
    /// Create a key and print it once (only its hash is stored).
    Create {
        /// `read` (dashboards), `write` (pipelines, the platform) or `admin`.
        #[arg(long)]
        role: hemotwin::store::keys::Role,
        /// A note on who uses the key.
        #[arg(long)]
        label: Option<String>,
        /// Scope the key to this cohort (repeat for several): it then sees and changes
        /// only participants of those cohorts; not for an admin key.
        #[arg(long = "cohort")]
        cohorts: Vec<String>,
        /// Database URL: `sqlite://FILE` or `postgres://USER@HOST/DB`.
        #[arg(
            long,
            env = "HEMOTWIN_DATABASE_URL",
            default_value = "sqlite://hemotwin.db"
        )]
        database_url: String,
    },
    /// List every key (id, role, label, created, last used, cohorts, revoked), one per
    /// line.
    List {
        /// Database URL: `sqlite://FILE` or `postgres://USER@HOST/DB`.
        #[arg(
            long,
            env = "HEMOTWIN_DATABASE_URL",
            default_value = "sqlite://hemotwin.db"
        )]
        database_url: String,
    },
    /// Revoke a key at once (the last admin key that works cannot be revoked).
    Revoke {
        /// The key's id, as `list` shows it.
        id: i64,
        /// Database URL: `sqlite://FILE` or `postgres://USER@HOST/DB`.
        #[arg(
            long,
            env = "HEMOTWIN_DATABASE_URL",
            default_value = "sqlite://hemotwin.db"
        )]
        database_url: String,
    },
}

/// The arguments of `hemotwin cohort`.
#[derive(clap::Args)]
pub struct CohortArgs {
    /// Cohort tag.
    pub tag: String,
    /// Which statistic.
    #[arg(value_enum)]
    pub statistic: CohortStatistic,
    /// Database URL: `sqlite://FILE` or `postgres://USER@HOST/DB`.
    #[arg(
        long,
        env = "HEMOTWIN_DATABASE_URL",
        default_value = "sqlite://hemotwin.db"
    )]
    pub database_url: String,
    /// Model of the fits (default closed).
    #[arg(long, value_enum)]
    pub model: Option<Model>,
    /// Pressure kind of the fits (needed when the cohort has several).
    #[arg(long)]
    pub pressure_kind: Option<String>,
    /// Parameter (regression, paired).
    #[arg(long)]
    pub parameter: Option<ParamName>,
    /// Comma-separated covariates (regression): baseline, age, sex, bmi, sv,
    /// vo2max and their changes.
    #[arg(long)]
    pub covariates: Option<String>,
    /// `ols` (the change from first to last visit) or `mixed` (random intercept
    /// over all visits) (regression).
    #[arg(long)]
    pub method: Option<String>,
    /// `models`, `pressure_kinds` or `windkessel` (paired).
    #[arg(long)]
    pub compare: Option<String>,
    /// Which finger estimates: `recorded` (default) or `central` (uploads with a
    /// transfer to central pressure); for `pressure_kind=finger` statistics and the
    /// `pressure_kinds` and `windkessel` comparisons.
    #[arg(long)]
    pub finger: Option<String>,
    /// `trusted` (default: converged fits, estimates off their bounds and
    /// identifiable) or `all`.
    #[arg(long)]
    pub estimates: Option<String>,
}

/// The arguments of `hemotwin export`.
#[derive(clap::Args)]
pub struct ExportArgs {
    /// Database URL: `sqlite://FILE` or `postgres://USER@HOST/DB`.
    #[arg(
        long,
        env = "HEMOTWIN_DATABASE_URL",
        default_value = "sqlite://hemotwin.db"
    )]
    pub database_url: String,
    /// File to write (default: standard output).
    #[arg(long)]
    pub output: Option<PathBuf>,
}

/// The arguments of `hemotwin audit`.
#[derive(clap::Args)]
pub struct AuditArgs {
    /// Database URL: `sqlite://FILE` or `postgres://USER@HOST/DB`.
    #[arg(
        long,
        env = "HEMOTWIN_DATABASE_URL",
        default_value = "sqlite://hemotwin.db"
    )]
    pub database_url: String,
    /// Only entries concerning this participant.
    #[arg(long)]
    pub participant: Option<i64>,
    /// Only requests made with this key id.
    #[arg(long)]
    pub key: Option<i64>,
    /// Only entries at or after this RFC 3339 UTC time.
    #[arg(long)]
    pub since: Option<String>,
    /// Only entries before this RFC 3339 UTC time.
    #[arg(long)]
    pub until: Option<String>,
    /// Entries after this id (the last one printed before).
    #[arg(long, default_value_t = 0)]
    pub after: i64,
    /// At most this many entries.
    #[arg(long, default_value_t = 1000)]
    pub limit: i64,
}

/// The arguments of `hemotwin import`.
#[derive(clap::Args)]
pub struct ImportArgs {
    /// Database URL of the new store.
    #[arg(long, env = "HEMOTWIN_DATABASE_URL")]
    pub database_url: String,
    /// File to read (default: standard input).
    #[arg(long)]
    pub input: Option<PathBuf>,
}

/// The statistics of `hemotwin cohort`.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum CohortStatistic {
    /// Single-visit, multiple-visit and population IQR/median per parameter.
    Variability,
    /// Correlation of the model's and the conventional estimates' changes.
    Changes,
    /// OLS of a parameter's z-scored change, or a random-intercept mixed model.
    Regression,
    /// Paired t-test: closed against open loop, or finger against carotid.
    Paired,
}

/// `3 participants, 6 measurements, …`.
fn counts_text(counts: &hemotwin::store::transfer::Counts) -> String {
    let mut merged: Vec<(&str, u64)> = Vec::new();
    for &(table, n) in counts {
        match merged.iter_mut().find(|(t, _)| *t == table) {
            Some((_, total)) => *total += n,
            None => merged.push((table, n)),
        }
    }
    merged
        .iter()
        .map(|(table, n)| format!("{n} {table}"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// A `sqlite://` URL's file must exist (a store command does not create one).
fn existing_database(url: &str) -> anyhow::Result<()> {
    match sqlite_file(url) {
        Some(path) if !path.exists() => anyhow::bail!("no database at {}", path.display()),
        _ => Ok(()),
    }
}

/// `hemotwin apikey`.
pub fn apikey(action: ApikeyAction) -> anyhow::Result<String> {
    runtime()?.block_on(async {
        let url = match &action {
            ApikeyAction::Create { database_url, .. }
            | ApikeyAction::List { database_url }
            | ApikeyAction::Revoke { database_url, .. } => database_url,
        };
        let pool = hemotwin::store::connect(url).await?;
        use hemotwin::store::keys;
        match action {
            ApikeyAction::Create {
                role,
                label,
                cohorts,
                ..
            } => {
                let cohorts = keys::checked_cohorts(role, &cohorts)
                    .map_err(|e| anyhow::anyhow!("--cohort: {e}"))?;
                let (_, token) = keys::create_key(&pool, role, label.as_deref(), &cohorts).await?;
                Ok(token)
            }
            ApikeyAction::List { .. } => {
                let list = keys::list(&pool).await?;
                Ok(list
                    .iter()
                    .map(|k| {
                        format!(
                            "{}\t{}\t{}\tcreated {}\tlast used {}\t{}\t{}",
                            k.id,
                            k.role,
                            k.label.as_deref().unwrap_or("-"),
                            k.created_at,
                            k.last_used_at.as_deref().unwrap_or("never"),
                            if k.cohorts.is_empty() {
                                "every participant".to_string()
                            } else {
                                format!("cohorts {}", k.cohorts.join(","))
                            },
                            k.revoked_at
                                .as_deref()
                                .map_or("active".to_string(), |t| format!("revoked {t}"))
                        )
                    })
                    .collect::<Vec<_>>()
                    .join("\n"))
            }
            ApikeyAction::Revoke { id, .. } => {
                let k = keys::revoke(&pool, id).await?;
                Ok(format!("key {} ({}) revoked", k.id, k.role))
            }
        }
    })
}

/// `hemotwin audit`: the matching entries of the audit trail, oldest first, one JSON
/// object per line (the fields of `GET /v1/audit`).
pub fn audit(args: AuditArgs) -> anyhow::Result<String> {
    existing_database(&args.database_url)?;
    anyhow::ensure!(args.limit >= 1, "--limit must be at least 1");
    for (flag, time) in [("--since", &args.since), ("--until", &args.until)] {
        if let Some(t) = time {
            anyhow::ensure!(
                hemotwin::api::looks_like_rfc3339(t),
                "{flag} expects an RFC 3339 UTC time such as 2026-01-31T12:00:00Z, got `{t}`"
            );
        }
    }
    runtime()?.block_on(async {
        let pool = hemotwin::store::connect(&args.database_url).await?;
        let filter = hemotwin::store::audit::Filter {
            participant_id: args.participant,
            key_id: args.key,
            since: args.since,
            until: args.until,
            after: args.after,
            limit: args.limit,
        };
        let events = hemotwin::store::audit::list(&pool, &filter).await?;
        let lines: Vec<String> = events
            .iter()
            .map(serde_json::to_string)
            .collect::<Result<_, _>>()?;
        Ok(lines.join("\n"))
    })
}

/// `hemotwin cohort`.
pub fn cohort(args: CohortArgs) -> anyhow::Result<String> {
    let CohortArgs {
        tag,
        statistic,
        database_url,
        model,
        pressure_kind,
        parameter,
        covariates,
        method,
        compare,
        finger,
        estimates,
    } = args;
    use hemotwin::analysis::cohort_views::{self, CohortRequest};
    // The flags as the API's query: the same request type, parsed by the same rules.
    let query: serde_json::Map<String, serde_json::Value> = [
        ("model", model.map(|m| Circulation::from(m).to_string())),
        ("pressure_kind", pressure_kind),
        ("parameter", parameter.map(|p| p.as_str().to_string())),
        ("covariates", covariates),
        ("method", method),
        ("compare", compare),
        ("finger", finger),
        ("estimates", estimates),
    ]
    .into_iter()
    .filter_map(|(name, value)| Some((name.to_string(), serde_json::Value::String(value?))))
    .collect();
    let query = serde_json::Value::Object(query);
    let request = match statistic {
        CohortStatistic::Variability => CohortRequest::Variability(serde_json::from_value(query)?),
        CohortStatistic::Changes => CohortRequest::Changes(serde_json::from_value(query)?),
        CohortStatistic::Regression => CohortRequest::Regression(serde_json::from_value(query)?),
        CohortStatistic::Paired => CohortRequest::Paired(serde_json::from_value(query)?),
    };
    existing_database(&database_url)?;
    runtime()?.block_on(async {
        let pool = hemotwin::store::connect(&database_url).await?;
        let data = hemotwin::store::cohorts::load(&pool, &tag, &request).await?;
        let answer = cohort_views::answer(&tag, &request, data)?;
        // Compact, as the API's body.
        Ok(serde_json::to_string(&answer)?)
    })
}

/// `hemotwin export`.
pub fn export(args: ExportArgs) -> anyhow::Result<String> {
    let ExportArgs {
        database_url,
        output,
    } = args;
    existing_database(&database_url)?;
    runtime()?.block_on(async {
        let pool = hemotwin::store::connect(&database_url).await?;
        let counts = match &output {
            Some(path) => {
                let file = std::fs::File::create(path)
                    .with_context(|| format!("cannot write {}", path.display()))?;
                let mut out = std::io::BufWriter::new(file);
                hemotwin::store::transfer::export(&pool, &mut out).await
            }
            None => {
                let mut out = std::io::BufWriter::new(std::io::stdout().lock());
                hemotwin::store::transfer::export(&pool, &mut out).await
            }
        }?;
        eprintln!("hemotwin: exported {}", counts_text(&counts));
        Ok(String::new())
    })
}

/// `hemotwin import`.
pub fn import(args: ImportArgs) -> anyhow::Result<String> {
    let ImportArgs {
        database_url,
        input,
    } = args;
    runtime()?.block_on(async {
        let pool = hemotwin::store::connect(&database_url).await?;
        let counts = match &input {
            Some(path) => {
                let file = std::fs::File::open(path)
                    .with_context(|| format!("cannot read {}", path.display()))?;
                hemotwin::store::transfer::import(&pool, std::io::BufReader::new(file)).await
            }
            None => hemotwin::store::transfer::import(&pool, std::io::stdin().lock()).await,
        }?;
        Ok(format!("hemotwin: imported {}", counts_text(&counts)))
    })
}
