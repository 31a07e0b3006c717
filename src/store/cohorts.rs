//! Loading what a cohort question is answered from
//! ([`crate::analysis::cohort_views::CohortData`]): the cohort's fits of the models the
//! question reads and, where it needs them, the newest posteriors of those fits.

use crate::analysis::cohort_views::{CohortData, CohortRequest};
use sqlx::AnyPool;

/// The data `request` on cohort `tag` is answered from.
pub async fn load(pool: &AnyPool, tag: &str, request: &CohortRequest) -> sqlx::Result<CohortData> {
    let mut data = CohortData::default();
    for model in request.models() {
        data.fits
            .insert(model, super::fits::of_cohort(pool, tag, model).await?);
    }
    if request.needs_posteriors() {
        data.posteriors = super::posteriors::latest_of_cohort(pool, tag).await?;
    }
    Ok(data)
}
