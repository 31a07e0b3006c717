openapi: 3.1.0
info:
  title: hemotwin
  version: 0.1.0
  description: |
    Personalised cardiovascular models for hypertension care. Upload one visit's
    pressure and flow cycle with cuff pressures and stroke volume; hemotwin fits an
    LV-elastance + three-element-Windkessel model (open and closed loop) by paper 2's
    multi-start trust-region-reflective estimation, stores the result, and tracks each
    participant's parameters across visits. A fit's personalised twin answers what-if
    questions (`/v1/fits/{id}/simulate`); cohort statistics (variability, change
    correlations, regression, paired tests) run over the fits of a cohort tag.

    Every `/v1` route needs `Authorization: Bearer <key>` of a key that was not
    revoked (401 otherwise): `/v1/keys` needs an `admin` key, other GETs a `read` key,
    other methods a `write` key (403 otherwise). A key scoped to cohorts reaches only
    the participants of those cohorts and what belongs to them: anything else answers
    404 exactly as a resource that does not exist (see `POST /v1/keys`). Writes (every method but GET) are
    rate-limited per key (`--write-rate` per second, a burst of twice that): past it
    they get 429 with Retry-After and store nothing. Errors are `application/problem+json` (RFC 9457) with
    a field-level `errors` list for validation; a rejected request stores nothing.
    Lists are ordered by id and paged with `after` and `limit`; `updated_since` keeps
    items changed at or after a time. Single resources send an `ETag` and answer a
    matching `If-None-Match` with 304. Units: mL, mmHg, s.
servers:
  - url: http://127.0.0.1:8080
components:
  securitySchemes:
    apiKey:
      type: http
      scheme: bearer
  parameters:
    Id:
      name: id
      in: path
      required: true
      description: A positive integer; anything else names no resource (404).
      schema: {type: integer, minimum: 1, maximum: 9223372036854775807}
    After:
      name: after
      in: query
      description: Last id of the previous page.
      schema: {type: integer, minimum: 0, maximum: 9223372036854775807}
    Limit:
      name: limit
      in: query
      schema: {type: integer, minimum: 1, maximum: 500, default: 50}
    UpdatedSince:
      name: updated_since
      in: query
      description: RFC 3339 UTC time, e.g. 2026-01-31T12:00:00Z.
      schema: {type: string, pattern: '^[0-9]{4}-(0[1-9]|1[0-2])-(0[1-9]|[12][0-9]|3[01])T([01][0-9]|2[0-3]):[0-5][0-9]:[0-5][0-9](\.[0-9]+)?Z$'}
    IdempotencyKey:
      name: Idempotency-Key
      in: header
      required: false
      description: |
        1 to 255 visible ASCII characters, per API key. A retry with the same key and
        the same request gets the resource the first one created (201 with
        `Idempotent-Replayed: true`) and stores nothing new, also after a crash (the key
        is recorded in the creating transaction); the same key with another request
        gets 422.
      schema: {type: string, pattern: '^[!-~]{1,255}$'}
    IfNoneMatch:
      name: If-None-Match
      in: header
      schema: {type: string}
    Model:
      name: model
      in: query
      schema: {type: string, enum: [open, closed]}
    Estimates:
      name: estimates
      in: query
      description: |
        Which estimates the statistic uses. `trusted` (default): only what can be read
        as a measurement — fits that converged, and of those the parameters the data
        determine at least weakly (`determination` not `not_determined`; a participant
        left without visits drops out). `all`: every stored estimate, as the thesis'
        cohort analyses did. Either way `quality` counts, over every fit, the
        unconverged fits and per parameter the estimates not determined, weakly
        determined, at a bound, and left out by `trusted`. A cohort without one converged fit is a 422 naming
        `estimates` under `trusted`.
      schema: {type: string, enum: [trusted, all], default: trusted}
    PressureKind:
      name: pressure_kind
      in: query
      schema: {type: string, enum: [carotid, finger, aortic]}
    Finger:
      name: finger
      in: query
      description: Of finger fits, those of the waveform as recorded or of the central one a transfer made of it (docs/formats.md); the two never mix in one series or statistic.
      schema: {type: string, enum: [recorded, central]}
  responses:
    Problem:
      description: An error (problem+json).
      content:
        application/problem+json:
          schema: {$ref: '#/components/schemas/Problem'}
    NotModified:
      description: The resource matches If-None-Match.
    BadRequest:
      description: The body is not JSON, or not sent as `application/json`.
      content:
        application/problem+json:
          schema: {$ref: '#/components/schemas/Problem'}
    Unauthorized:
      description: No API key, an unknown one, or a revoked one.
      content:
        application/problem+json:
          schema: {$ref: '#/components/schemas/Problem'}
    Forbidden:
      description: "The key's role is below the route's: read for GET, write for other methods, admin for /v1/keys and /v1/audit."
      content:
        application/problem+json:
          schema: {$ref: '#/components/schemas/Problem'}
    NotFound:
      description: No such resource (an id that is not a number names none).
      content:
        application/problem+json:
          schema: {$ref: '#/components/schemas/Problem'}
    Conflict:
      description: A unique value is taken, or the change is not allowed.
      content:
        application/problem+json:
          schema: {$ref: '#/components/schemas/Problem'}
    PayloadTooLarge:
      description: The body exceeds `--body-limit` (default 8 MiB).
      content:
        application/problem+json:
          schema: {$ref: '#/components/schemas/Problem'}
    Unprocessable:
      description: Invalid fields or an unknown query parameter, each named in `errors`; nothing was stored.
      content:
        application/problem+json:
          schema: {$ref: '#/components/schemas/Problem'}
    TooManyRequests:
      description: The key sent writes faster than `--write-rate`; nothing was stored. Retry after Retry-After seconds.
      headers:
        Retry-After: {schema: {type: integer, minimum: 1}}
      content:
        application/problem+json:
          schema: {$ref: '#/components/schemas/Problem'}
    QueueFull:
      description: The job queue is full; nothing was stored. Retry after Retry-After seconds.
      headers:
        Retry-After: {schema: {type: integer, minimum: 1}}
      content:
        application/problem+json:
          schema: {$ref: '#/components/schemas/Problem'}
  schemas:
    Problem:
      type: object
      additionalProperties: false
      required: [type, title, status, detail]
      properties:
        type: {type: string}
        title: {type: string}
        status: {type: integer}
        detail: {type: string}
        errors:
          type: array
          items:
            type: object
            additionalProperties: false
            required: [field, message]
            properties:
              field: {type: string, description: 'JSON path, e.g. pressure.samples[3]'}
              message: {type: string}
    ExternalId: {type: string, minLength: 1, maxLength: 100, pattern: '\S', description: 'Unique; not only white space.'}
    Sex: {type: string, enum: [female, male, other]}
    BirthYear: {type: integer, minimum: 1900, maximum: 2100}
    HeightCm: {type: number, minimum: 50, maximum: 250, description: cm}
    Cohort: {type: [string, 'null'], maxLength: 100, description: 'A tag for cohort statistics; null for none.'}
    ParticipantInput:
      type: object
      additionalProperties: false
      required: [external_id, sex, birth_year, height_cm]
      properties:
        external_id: {$ref: '#/components/schemas/ExternalId'}
        sex: {$ref: '#/components/schemas/Sex'}
        birth_year: {$ref: '#/components/schemas/BirthYear'}
        height_cm: {$ref: '#/components/schemas/HeightCm'}
        cohort: {$ref: '#/components/schemas/Cohort'}
    ParticipantPatch:
      type: object
      additionalProperties: false
      description: The fields to change; `cohort` null clears it.
      properties:
        external_id: {$ref: '#/components/schemas/ExternalId'}
        sex: {$ref: '#/components/schemas/Sex'}
        birth_year: {$ref: '#/components/schemas/BirthYear'}
        height_cm: {$ref: '#/components/schemas/HeightCm'}
        cohort: {$ref: '#/components/schemas/Cohort'}
    Participant:
      type: object
      additionalProperties: false
      required: [id, external_id, sex, birth_year, height_cm, cohort, created_at, updated_at]
      properties:
        id: {type: integer}
        external_id: {$ref: '#/components/schemas/ExternalId'}
        sex: {$ref: '#/components/schemas/Sex'}
        birth_year: {$ref: '#/components/schemas/BirthYear'}
        height_cm: {$ref: '#/components/schemas/HeightCm'}
        cohort: {$ref: '#/components/schemas/Cohort'}
        created_at: {type: string, format: date-time}
        updated_at: {type: string, format: date-time}
    Signal:
      type: object
      additionalProperties: false
      required: [samples]
      description: |
        One cycle from the systolic upstroke (or, with `preprocessing`, a raw recording):
        20 to 120 000 finite samples, with either a sampling rate or strictly increasing
        times of the same length; at most 5 000 samples per second and 600 s of
        recording. Larger signals are refused with 422 naming the field. Recordings are
        parsed and preprocessed off the request threads, within 20 s.
        Give exactly one of `sampling_rate_hz` and `times_s`. Without `preprocessing` the
        signal is one cycle of 0.25 to 3 s.
      oneOf:
        - required: [sampling_rate_hz]
        - required: [times_s]
      properties:
        samples: {type: array, items: {type: number}, minItems: 20, maxItems: 120000}
        sampling_rate_hz: {type: number, exclusiveMinimum: 0, maximum: 5000}
        times_s: {type: array, items: {type: number}, minItems: 20, maxItems: 120000, description: 's, strictly increasing, one per sample.'}
    PressureSignal:
      type: object
      additionalProperties: false
      required: [kind, samples]
      description: A Signal of pressure, with the kind of waveform.
      oneOf:
        - required: [sampling_rate_hz]
        - required: [times_s]
      properties:
        kind: {type: string, enum: [carotid, finger, aortic]}
        samples: {type: array, items: {type: number}, minItems: 20, maxItems: 120000}
        sampling_rate_hz: {type: number, exclusiveMinimum: 0, maximum: 5000}
        times_s: {type: array, items: {type: number}, minItems: 20, maxItems: 120000}
    MeasurementInput:
      type: object
      additionalProperties: false
      required: [weight_kg, sbp, dbp, bp_source, sv, sv_source, pressure, flow]
      description: |
        One visit. Give `measured_on` or `day_label` (or both). The heart period is the
        pressure cycle's duration; pressure and flow are resampled at 100 points over it
        (the flow cycle stretched to it). `models` defaults to both and is a set: one
        fit job per distinct model. The queue bound is checked in the upload's own
        transaction: concurrent uploads never queue more than the limit.
      properties:
        measured_on: {type: string, format: date}
        day_label: {type: string, minLength: 1, maxLength: 100}
        weight_kg: {type: number, minimum: 2, maximum: 400}
        height_cm: {type: number, minimum: 50, maximum: 250, description: If changed since registration.}
        sbp: {type: number, minimum: 40, maximum: 300, description: 'Brachial systolic, mmHg; must exceed dbp.'}
        dbp: {type: number, minimum: 20, maximum: 200}
        bp_source: {type: string, enum: [abpm_awake, office]}
        sv: {type: number, minimum: 1, maximum: 300, description: 'Stroke volume, mL.'}
        sv_source: {type: string, enum: ['4d', lvot]}
        sbp_sd:
          type: number
          exclusiveMinimum: 0
          maximum: 50
          description: |
            Measurement error (standard deviation) of sbp, mmHg, in the visit's
            likelihood. Defaults by bp_source: 3 (abpm_awake, the mean of many readings)
            or 6 (office). These errors often dominate the intervals of R_sys and C_ao.
        dbp_sd: {type: number, exclusiveMinimum: 0, maximum: 50, description: 'Of dbp, mmHg. Defaults: 2 (abpm_awake) or 4 (office).'}
        sv_sd: {type: number, exclusiveMinimum: 0, maximum: 100, description: 'Of sv, mL. Defaults: 5 % of sv (4d) or 10 % (lvot).'}
        mvp:
          type: number
          minimum: 0
          maximum: 30
          description: |
            The closed loop's assumed mean venous pressure, mmHg (default 6, paper 2's
            value, within the normal central venous pressure). The model cannot measure
            it: it enters the likelihood as a pseudo-measurement with `mvp_sd`, and C_sv
            and V_tot rest mostly on it.
        mvp_sd: {type: number, exclusiveMinimum: 0, maximum: 20, description: 'Standard deviation of the MVP assumption, mmHg (default 2).'}
        heart_rate: {type: number, minimum: 20, maximum: 250}
        vo2max: {type: number, minimum: 5, maximum: 100}
        esv: {type: number, minimum: 1, maximum: 500, description: 'End-systolic volume, mL (for the conventional E_max).'}
        pressure: {$ref: '#/components/schemas/PressureSignal'}
        flow: {$ref: '#/components/schemas/Signal'}
        models:
          type: array
          minItems: 1
          items: {type: string, enum: [open, closed]}
        preprocessing:
          type: object
          additionalProperties: false
          required: [mode]
          description: |
            Present when `pressure` and `flow` are raw multi-cycle recordings: cycles are
            detected (onset at the end-diastolic foot), distorted beats dropped with a
            reason, the pressure cycle averaged (`average`, carotid) or the first clean
            one taken (`first_clean`, finger), the flow cycle aligned at its upstroke and
            stretched to the heart period, pressure calibrated to sbp/dbp and flow to sv.
            A recording with fewer than two usable cycles, a flat line, gaps in the flow
            or no forward flow is refused with 422.
          properties:
            mode: {type: string, enum: [average, first_clean]}
        transfer:
          type: string
          enum: [radial_to_aortic, brachial_to_aortic]
          description: |
            Turn a peripheral pressure cycle (pressure kind `finger`) into an aortic one
            before the fits, by the generalised transfer function of Karamanoglu et al.
            1993: each harmonic up to 9 Hz divided by the published peripheral-over-
            aortic function, higher ones dropped, the result re-calibrated to the
            cycle's mean and diastolic pressure; the systolic target is lowered by the
            amplification removed. `radial_to_aortic` for a radial (or raw finger)
            waveform, `brachial_to_aortic` for a waveform at brachial level, as
            finger-cuff devices export it after their own reconstruction. The
            measurement's `transfer` says what was done.
    Measurement:
      type: object
      additionalProperties: false
      required: [id, participant_id, pressure_kind, input, period, bsa, jobs, created_at, updated_at]
      properties:
        id: {type: integer}
        participant_id: {type: integer}
        measured_on: {type: [string, 'null']}
        day_label: {type: [string, 'null']}
        pressure_kind: {type: string}
        input: {$ref: '#/components/schemas/MeasurementInput'}
        period: {type: number, description: 'Heart period used, s.'}
        bsa: {type: number, description: 'Body surface area used, m².'}
        preprocessing:
          type: object
          description: |
            For raw recordings: beats found, used and dropped (each with onset, end and
            the reason), period, onsets used, calibration targets and factors, fallbacks.
        transfer:
          type: object
          additionalProperties: false
          required: [transfer, peripheral_sbp, peripheral_dbp, mean_pressure, central_sbp, harmonics]
          description: When the upload asked for a transfer to central pressure, what it did (mmHg).
          properties:
            transfer: {type: string, enum: [radial_to_aortic, brachial_to_aortic]}
            peripheral_sbp: {type: number}
            peripheral_dbp: {type: number, description: Also the central cycle's minimum.}
            mean_pressure: {type: number, description: 'The mean of both cycles.'}
            central_sbp: {type: number, description: The central cycle's maximum.}
            harmonics: {type: integer, description: 'Harmonics kept (those at or below 9 Hz).'}
        jobs:
          type: array
          items:
            type: object
            additionalProperties: false
            properties:
              id: {type: integer}
              href: {type: string}
        created_at: {type: string}
        updated_at: {type: string}
    MeasurementSummary:
      type: object
      additionalProperties: false
      description: A measurement in a list; the upload and the preprocessing report are on its own route (href).
      properties:
        id: {type: integer}
        href: {type: string}
        participant_id: {type: integer}
        measured_on: {type: [string, 'null']}
        day_label: {type: [string, 'null']}
        pressure_kind: {type: string}
        period: {type: number}
        bsa: {type: number}
        jobs:
          type: array
          items:
            type: object
            additionalProperties: false
            properties:
              id: {type: integer}
              href: {type: string}
        created_at: {type: string}
        updated_at: {type: string}
    Job:
      type: object
      additionalProperties: false
      required: [id, model, kind, state, progress, attempts, created_at, updated_at]
      properties:
        id: {type: integer}
        measurement_id: {type: integer, description: 'The measurement a fit job fits (or whose fit a profile job or twin study works on); absent for an analysis of a model.'}
        model: {type: string, enum: [open, closed]}
        kind: {type: string, enum: [fit, profile, posterior, sensitivity, ssrm], description: 'fit: fit the measurement; profile: profile the parameters of a stored fit; posterior: sample the posterior of a stored fit; sensitivity, ssrm: an analysis (see /v1/analyses).'}
        profiles_fit: {type: string, description: URL of the fit a profile job profiles.}
        posterior_fit: {type: string, description: URL of the fit a posterior job samples.}
        state: {type: string, enum: [queued, running, succeeded, failed, cancelled]}
        progress:
          description: Fits (or profile refits, or SSRM fits) done and planned; for a sensitivity study, simulations; for a posterior, the sampler's iterations (all chains, warm-up included).
          oneOf:
            - type: object
              required: [iterations_done, iterations_planned]
              additionalProperties: false
              properties:
                iterations_done: {type: integer}
                iterations_planned: {type: integer, description: 'At most: a posterior that stops once reliable ends below it.'}
            - type: object
              required: [fits_done, fits_planned]
              additionalProperties: false
              properties:
                fits_done: {type: integer}
                fits_planned: {type: integer}
            - type: object
              required: [simulations_done, simulations_planned]
              additionalProperties: false
              properties:
                simulations_done: {type: integer}
                simulations_planned: {type: integer}
        attempts: {type: integer}
        error: {type: string}
        fit: {type: string, description: URL of the fit once a fit job succeeded.}
        profiles: {type: string, description: URL of the profiles once a profile job succeeded.}
        posterior: {type: string, description: URL of the posterior once a posterior job succeeded.}
        analysis: {type: string, description: URL of an analysis job's state and report.}
        created_at: {type: string}
        started_at: {type: [string, 'null']}
        lease_until: {type: string, description: 'While running: until when its worker holds it (renewed every third of the lease); an expired lease sends the job back to the queue.'}
        finished_at: {type: [string, 'null']}
        updated_at: {type: string}
    SensitivityRequest:
      type: object
      additionalProperties: false
      not: {required: [nominal, fit_id], description: 'A twin''s study is centred on its estimate: nominal or fit_id, not both.'}
      dependentRequired: {relative: [fit_id]}
      description: |
        A Sobol study (paper 1 section 2.4): every parameter of the model but the period
        (or, with fit_id, every free parameter of the fit) independent and uniform on its
        range; Saltelli sampling of N base samples (N·(d + 2) simulations for d
        parameters varied, at most 55 000), Saltelli 2010 main and Jansen total
        indices with bootstrap 95 % intervals; for the waveforms P_ao, V_lv and Q_lvao their variance-weighted time
        averages TAS_M and TAS_T, for the indices (P_sys, P_dia, PP, MAP, SV, Q_max, EDV,
        ESV) the plain indices, each with a ranking. Ranges must lie in the box
        /v1/simulate accepts (SimulationParams). About 12 000 simulations per second on
        2 cores.
      properties:
        model: {type: string, enum: [open, closed], description: 'Default closed; with fit_id the fit''s (a different one is 422).'}
        nominal: {$ref: '#/components/schemas/SimulationParams'}
        fit_id: {type: integer, minimum: 1, maximum: 9223372036854775807, description: 'Study this fit''s twin: its free parameters over their 95 % intervals clipped to the fit''s box (±spread where a parameter has no interval or sits at a bound), the others at the estimate. Not with nominal.'}
        relative: {type: boolean, description: 'With fit_id: ±spread around the estimate for every free parameter instead of the intervals.'}
        spread: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1, default: 0.1, description: Relative half-width of the ranges not given explicitly.}
        ranges:
          type: object
          description: 'Explicit ranges [lower, upper] by parameter name, replacing the relative or interval ones.'
          propertyNames: {$ref: '#/components/schemas/ParamNameEnum'}
          additionalProperties:
            type: array
            items: {type: number}
            minItems: 2
            maxItems: 2
        fixed: {type: array, items: {$ref: '#/components/schemas/ParamNameEnum'}, description: 'Parameters left out of the study (they stay at the nominal value or estimate).'}
        samples: {type: integer, minimum: 16, maximum: 5000, default: 2500, description: 'Base samples N.'}
        bootstrap: {type: integer, minimum: 10, maximum: 1000, default: 100}
        seed: {type: integer, minimum: 0, maximum: 9007199254740992, default: 1, description: Seed of the bootstrap.}
    SsrmRequest:
      type: object
      additionalProperties: false
      required: [scenario]
      description: |
        Paper 1's stepwise subset reduction on the closed loop: the n most sensitive
        parameters estimated from synthetic data made with paper 1's true values (the
        others fixed at their truth, or 30 % above in scenario X), n = 9 … 1, from
        `starts` perturbed starts each; per parameter and subset MAPE, MPE and the SD of
        the absolute percentage errors over the fits within 125 % of the subset's best
        cost.
      properties:
        scenario:
          type: string
          enum: [I, II, III, IV, V, VI, VII, VIII, IX, X]
          description: 'I/III clinical indices, II/IV waveforms (without/with 5 % noise), V/VI with the venous pressure, VII/VIII t_peak/C_sv always fixed, IX a new noise draw per fit, X the others fixed 30 % off.'
        starts: {type: integer, minimum: 1, maximum: 200, default: 50, description: Fits per subset N_s.}
        seed: {type: integer, minimum: 0, maximum: 9007199254740992, default: 112233, description: Seed of the starts.}
        noise_seed: {type: integer, minimum: 0, maximum: 9007199254740992, default: 20231, description: Seed of the noise.}
        ranking:
          type: array
          description: 'Parameters by decreasing sensitivity (default paper 1''s TAS_T(P_ao) ranking: v_tot, e_max, c_ao, r_sys, t_peak, c_sv, e_min, z_ao, r_mv); closed-loop parameters other than the period, each once.'
          items: {$ref: '#/components/schemas/ParamNameEnum'}
          minItems: 1
    Analysis:
      type: object
      additionalProperties: false
      required: [id, kind, model, state, job, created_at, setup]
      properties:
        id: {type: integer, description: The analysis' job id.}
        kind: {type: string, enum: [sensitivity, ssrm]}
        model: {type: string, enum: [open, closed]}
        fit: {type: string, description: URL of the fit whose twin a sensitivity study varies.}
        state: {type: string, enum: [queued, running, succeeded, failed, cancelled]}
        job: {type: string, description: URL of the job (progress, cancellation).}
        error: {type: string}
        created_at: {type: string}
        finished_at: {type: [string, 'null']}
        setup: {type: object, description: 'The study as resolved when it was accepted (every range with where it comes from: relative, given or interval); what runs.'}
        report:
          type: object
          description: |
            Once succeeded. Sensitivity: simulations, rows_dropped (base samples whose
            simulation failed; over 1 % fails the job), and per output its kind
            (waveform or index), each parameter's main and total index (TAS for
            waveforms) with bootstrap 95 % intervals, and the ranking by total index.
            SSRM: per subset (largest first) the free parameters, fits run and kept, and
            per parameter mape, mpe and ape_sd (%).
    Params:
      type: object
      additionalProperties: false
      description: Model parameters (mL, mmHg, s); c_sv and v_tot only in the closed loop.
      properties:
        c_ao: {type: number}
        c_sv: {type: number}
        e_max: {type: number}
        e_min: {type: number}
        r_mv: {type: number}
        r_sys: {type: number}
        period: {type: number}
        t_peak: {type: number}
        v_tot: {type: number}
        z_ao: {type: number}
    Fit:
      type: object
      additionalProperties: false
      description: |
        The estimate, raw and BSA-indexed: the maximum of the visit's likelihood
        (`objective: likelihood`; paper 2's many-start heuristic applied to it, the best
        kept fit) or, for `objective: paper2`, the mean of the kept fits of paper 2's
        cost. `likelihood` states the model of the data (every residual group's noise SD,
        estimated or stated, and the MVP assumption). How sure it is: `convergence` (did
        the optimiser reach one reproducible minimum), `uncertainty` (standard errors,
        95 % intervals inside the box, bound hits, conditioning, the local rank, and per
        parameter `determination`: how well the data determine it), `alignment` (how
        the estimate moves when the flow is shifted against the pressure); the kept
        fits' spread as `optimiser_agreement` (q25, median, q75, IQR/median: how well the
        optimiser agrees with itself, not an uncertainty); every start and fit; cost;
        fit quality (percentage errors of P_sys, P_dia, SV, MVP and quartiles of the
        absolute waveform errors, paper 2 Table 4); measured and fitted waveforms;
        conventional estimates (C = SV/PP, R = MAP/CO, E_max = SBP/ESV); and the isolated
        Windkessel fitted to the same pressure and flow (`windkessel`).
      properties:
        id: {type: integer}
        job_id: {type: integer}
        measurement_id: {type: integer}
        posterior:
          type: object
          additionalProperties: false
          required: [url, job_id, reliable, determination]
          description: |
            The fit's newest posterior, where one was sampled (docs/posterior.md). Where
            it is reliable, its labels, not uncertainty's, are the ones /changes and the
            trend picture read.
          properties:
            url: {type: string}
            job_id: {type: integer}
            reliable: {type: boolean}
            determination:
              type: object
              additionalProperties: {type: string, enum: [not_determined, weakly_determined, determined]}
        model: {type: string}
        objective: {type: string, enum: [likelihood, paper2]}
        likelihood:
          type: object
          additionalProperties: false
          description: The likelihood behind `uncertainty`, as settled at its optimum. Absent from fits stored before it existed.
          properties:
            noise:
              type: object
              additionalProperties: false
              description: 'Noise SDs: pressure (mmHg) and flow (mL/s) estimated from the residuals; sbp, dbp (mmHg) and sv (mL) stated; mvp the closed loop''s assumption (mean, sd, mmHg).'
              properties:
                pressure: {type: number}
                flow: {type: number}
                sbp: {type: number}
                dbp: {type: number}
                sv: {type: number}
                mvp:
                  type: object
                  additionalProperties: false
                  properties:
                    mean: {type: number}
                    sd: {type: number}
            noise_iterations: {type: integer, description: Refits while the waveform SDs settled.}
            noise_settled: {type: boolean}
            cost: {type: number, description: −ln L + const at the optimum.}
        estimate: {$ref: '#/components/schemas/Params'}
        estimate_bsa_indexed: {type: object, additionalProperties: {type: number}}
        bsa: {type: number}
        convergence: {$ref: '#/components/schemas/FitConvergence'}
        uncertainty: {$ref: '#/components/schemas/Uncertainty'}
        alignment: {$ref: '#/components/schemas/AlignmentSensitivity'}
        optimiser_agreement: {type: array, items: {$ref: '#/components/schemas/Spread'}}
        cost: {type: number}
        kept: {type: array, items: {type: integer}, description: Indices into `ensemble` of the kept fits.}
        ensemble:
          type: array
          description: Every fit from every start.
          items:
            type: object
            additionalProperties: false
            required: [stage, start, x, cost, optimality, nfev, njev, termination, error]
            properties:
              stage: {type: integer, enum: [1, 2], description: 'Paper 2''s stage (1 for paper 1).'}
              start: {type: array, items: {type: number}, description: In the order of the free parameters.}
              x: {type: array, items: {type: number}, description: The fitted point (the start when the fit failed).}
              cost: {type: [number, 'null'], description: '½‖r‖² at x; null when the fit failed.'}
              optimality: {type: [number, 'null'], description: First-order optimality at x; null when the fit failed.}
              nfev: {type: integer}
              njev: {type: integer}
              termination: {oneOf: [{type: string, enum: [max_nfev, gtol, ftol, xtol, ftol_xtol]}, {type: 'null'}], description: Why the solver stopped; null when it could not run.}
              error: {type: [string, 'null']}
        quality:
          type: object
          additionalProperties: false
          description: 'Paper 2 Table 4: percentage errors of the fitted P_sys, P_dia, SV (and MVP in the closed loop) against the measured, and quartiles of the absolute waveform errors (mmHg, mL/s).'
          required: [p_sys_error_pct, p_dia_error_pct, sv_error_pct, mvp_error_pct, pressure_abs_error, flow_abs_error]
          properties:
            p_sys_error_pct: {type: number}
            p_dia_error_pct: {type: number}
            sv_error_pct: {type: number}
            mvp_error_pct: {type: [number, 'null']}
            pressure_abs_error: {$ref: '#/components/schemas/ErrorQuartiles'}
            flow_abs_error: {$ref: '#/components/schemas/ErrorQuartiles'}
        conventional:
          type: object
          additionalProperties: false
          description: 'C = SV/PP (mL/mmHg), R = MAP/CO (mmHg·s/mL), E_max = SBP/ESV (mmHg/mL, where ESV was measured).'
          required: [c_ao, r_sys, e_max]
          properties:
            c_ao: {type: number}
            r_sys: {type: number}
            e_max: {type: [number, 'null']}
        indices: {$ref: '#/components/schemas/Indices'}
        waveforms:
          type: object
          additionalProperties: false
          description: The measured and fitted cycle at the sample times (s, mmHg, mL/s).
          required: [t, pressure_measured, pressure_fitted, flow_measured, flow_fitted]
          properties:
            t: {type: array, items: {type: number}}
            pressure_measured: {type: array, items: {type: number}}
            pressure_fitted: {type: array, items: {type: number}}
            flow_measured: {type: array, items: {type: number}}
            flow_fitted: {type: array, items: {type: number}}
        windkessel: {$ref: '#/components/schemas/WindkesselFit'}
        created_at: {type: string}
    WindkesselFit:
      type: object
      additionalProperties: false
      description: |
        The isolated three-element Windkessel fitted to the same pressure and flow,
        beside the combined model (flow in, pressure out; docs/model.md, "The isolated
        Windkessel"): R_sys, C_ao and Z_ao free in the combined fit's boxes, P_out fixed
        at the combined model's venous pressure, 6 mmHg. Its likelihood
        (docs/likelihood.md, "The isolated Windkessel") is the visit's waveform noise
        model with the combined fit's SDs (`noise`), the flow's noise carried through the
        model to the pressure; `uncertainty` and `convergence` read as the combined
        fit's, `determination` included. `ratio_to_model` is each estimate over the
        combined model's. Absent from fits stored before it existed.
      required: [estimate, estimate_bsa_indexed, p_out, noise, cost, convergence, uncertainty, starts, pressure_fitted, pressure_abs_error, ratio_to_model]
      properties:
        estimate: {$ref: '#/components/schemas/WindkesselValues'}
        estimate_bsa_indexed: {$ref: '#/components/schemas/WindkesselValues'}
        p_out: {type: number, description: 'Outflow pressure, mmHg (fixed).'}
        noise:
          type: object
          additionalProperties: false
          required: [pressure, flow]
          properties:
            pressure: {type: number, description: mmHg}
            flow: {type: number, description: mL/s}
        cost: {type: number, description: −ln L + const at the estimate.}
        convergence:
          type: object
          additionalProperties: false
          required: [converged, starts, agreeing, reasons]
          description: '`converged`: the best fit stopped on a tolerance and at least half of the starts reached its cost (within 1e-6 relative).'
          properties:
            converged: {type: boolean}
            starts: {type: integer}
            agreeing: {type: integer}
            reasons: {type: array, items: {type: string}}
        uncertainty: {$ref: '#/components/schemas/Uncertainty'}
        starts:
          type: array
          description: Every start (R_sys, C_ao, Z_ao) and where its fit stopped.
          items:
            type: object
            additionalProperties: false
            required: [start, x, cost, termination]
            properties:
              start: {type: array, items: {type: number}, minItems: 3, maxItems: 3}
              x: {type: array, items: {type: number}, minItems: 3, maxItems: 3}
              cost: {type: number}
              termination: {type: string, enum: [max_nfev, gtol, ftol, xtol, ftol_xtol]}
        pressure_fitted: {type: array, items: {type: number}, description: 'The fitted pressure at the sample times, mmHg.'}
        pressure_abs_error: {$ref: '#/components/schemas/ErrorQuartiles'}
        ratio_to_model: {$ref: '#/components/schemas/WindkesselValues'}
    WindkesselValues:
      type: object
      additionalProperties: false
      required: [c_ao, r_sys, z_ao]
      properties:
        c_ao: {type: number}
        r_sys: {type: number}
        z_ao: {type: number}
    FitConvergence:
      type: object
      additionalProperties: false
      description: |
        `converged` is true when every kept fit stopped on ftol, xtol or gtol and the
        kept fits' costs agree within 1e-6 (relative, against at least 1e-8): the
        optimiser found one minimum from different starts. Otherwise `reasons` says why,
        and changes involving this fit are never called resolvable.
      properties:
        converged: {type: boolean}
        fits: {type: integer}
        fits_converged: {type: integer, description: Fits that stopped on a tolerance.}
        kept: {type: integer}
        kept_converged: {type: integer}
        best_cost: {type: number}
        kept_cost_spread: {type: number, description: (max − min)/min of the kept fits' costs.}
        estimate_cost_excess: {type: number, description: (cost at the estimate − best cost)/best cost.}
        reasons: {type: array, items: {type: string}}
    Uncertainty:
      type: object
      additionalProperties: false
      description: |
        How sure the estimate is, under the visit's likelihood (docs/likelihood.md), at
        its optimum. Every residual is divided by its noise SD (`noise`, in the data's
        units: pressure and flow estimated, sbp, dbp, sv and mvp stated), so the local
        covariance is (JᵀJ)⁻¹ by SVD of the scaled Jacobian J·diag(|θ|), singular values
        below 1e-6 of the largest dropped. Per parameter: `se` (delta method),
        `local_ci95` (θ̂ ± 1.96·se on the logit of the box, mapped back, so inside it) and
        `ci95`, the interval to read: where the profile of the likelihood rises
        ½·χ²₁(0.95) = 1.92 above the optimum (`interval: likelihood_ratio`), an end that
        does not rise that far before the box being the bound (`ci95_at_bound`).
        `determination` says how well the data determine the parameter: `not_determined`
        (on a bound, outside the local rank, or `ci95` over half the box — the value is
        an assumption), `determined` (`ci95` within a quarter of the box and a factor two,
        no end at a bound) or `weakly_determined`; `box_share` is the share of the box
        `ci95` covers (log scale for boxes spanning a decade). Assumptions: the model is
        right at the estimate, the residuals are independent with those SDs. A parameter
        `at_bound` is the edge of the box, not a measurement. Parameters after the rank
        in `pivot_order` (column-pivoted QR) are not locally identifiable and get no se.
      properties:
        residuals: {type: integer}
        free: {type: integer}
        noise:
          type: array
          items:
            type: object
            additionalProperties: false
            properties:
              group: {type: string, description: 'pressure, flow, sbp, dbp, sv, mvp (or residuals, for a cost that is no likelihood).'}
              residuals: {type: integer}
              sd: {type: number}
              stated: {type: boolean}
        quantile: {type: number, description: 'z(0.975) = 1.96.'}
        interval_scale: {type: string, enum: [linear, logit_of_box], description: 'The scale local_ci95 is computed on: the logit of the box, ln((θ − lo)/(hi − θ)), so it stays inside (linear: fits stored before).'}
        singular_values: {type: array, items: {type: number}}
        condition_number: {type: [number, 'null'], description: Null (infinite) when rank-deficient.}
        rank: {type: integer}
        rank_deficient: {type: boolean}
        pivot_order: {type: array, items: {type: string}}
        locally_identifiable: {type: array, items: {type: string}}
        not_locally_identifiable: {type: array, items: {type: string}}
        correlation: {type: array, items: {type: array, items: {type: [number, 'null']}}}
        parameters: {type: array, items: {$ref: '#/components/schemas/ParameterUncertainty'}}
    Determination:
      type: string
      enum: [determined, weakly_determined, not_determined]
      description: |
        How well the data determine a parameter, the one label every route, picture and
        statistic reads (docs/likelihood.md). not_determined: the value is an assumption
        (on a bound, outside the local rank, or a 95 % interval over half the box).
    AlignmentSensitivity:
      type: object
      additionalProperties: false
      description: |
        The visit refitted from the estimate with the flow shifted earlier and later by
        `shift_s` (a whole number of samples, at least 5 ms): the change of each
        parameter, %. Pressure and flow come from different devices; an estimate that
        moves more than its interval here hinges on their alignment.
      properties:
        shift_s: {type: number}
        shift_samples: {type: integer}
        converged: {type: boolean}
        parameters:
          type: array
          items:
            type: object
            additionalProperties: false
            properties:
              name: {type: string}
              flow_earlier_pct: {type: number}
              flow_later_pct: {type: number}
    ParameterUncertainty:
      type: object
      additionalProperties: false
      description: What the data say about one free parameter (see Uncertainty).
      required: [name, estimate, bounds, at_bound, locally_identifiable, se, relative_se, ci95, ci95_at_bound, interval, local_ci95, box_share, determination]
      properties:
        name: {$ref: '#/components/schemas/ParamNameEnum'}
        estimate: {type: number}
        bounds: {$ref: '#/components/schemas/Interval'}
        at_bound: {oneOf: [{type: string, enum: [lower, upper]}, {type: 'null'}], description: Within 0.5 % of the range from a bound.}
        locally_identifiable: {type: boolean, description: In the locally identifiable subset (the local rank).}
        se: {type: [number, 'null']}
        relative_se: {type: [number, 'null']}
        ci95: {oneOf: [{$ref: '#/components/schemas/Interval'}, {type: 'null'}]}
        ci95_at_bound: {type: array, items: {type: boolean}, minItems: 2, maxItems: 2}
        interval: {type: string, enum: [local, likelihood_ratio]}
        local_ci95: {oneOf: [{$ref: '#/components/schemas/Interval'}, {type: 'null'}]}
        box_share: {type: [number, 'null']}
        determination: {$ref: '#/components/schemas/Determination'}
    Interval:
      type: array
      description: '[lower, upper].'
      items: {type: number}
      minItems: 2
      maxItems: 2
    ErrorQuartiles:
      type: object
      additionalProperties: false
      required: [q25, median, q75]
      properties:
        q25: {type: number}
        median: {type: number}
        q75: {type: number}
    Indices:
      type: object
      additionalProperties: false
      description: Clinical indices of a simulated cycle (docs/model.md, "What is compared with data").
      required: [p_sys, p_dia, pp, map, sv, sv_volume, q_max, co, mvp, stroke_work, edv, esv]
      properties:
        p_sys: {type: number, description: 'Systolic pressure, mmHg.'}
        p_dia: {type: number, description: 'Diastolic pressure (at aortic-valve opening), mmHg.'}
        pp: {type: number, description: 'Pulse pressure, mmHg.'}
        map: {type: number, description: 'Mean arterial pressure, mmHg.'}
        sv: {type: number, description: 'Stroke volume, ∫Q_lvao dt, mL.'}
        sv_volume: {type: number, description: 'Stroke volume as EDV − ESV, mL.'}
        q_max: {type: number, description: 'Peak aortic flow, mL/s.'}
        co: {type: number, description: 'Cardiac output SV/T, mL/s.'}
        mvp: {type: number, description: 'Mean venous pressure, mmHg (6 in the open loop).'}
        stroke_work: {type: number, description: 'Area of the pressure–volume loop, mmHg·mL.'}
        edv: {type: number, description: 'End-diastolic volume, mL.'}
        esv: {type: number, description: 'End-systolic volume, mL.'}
    Spread:
      type: object
      additionalProperties: false
      description: 'The spread of one parameter over the kept multi-start fits: how well the optimiser agrees with itself, not an uncertainty.'
      required: [name, mean, median, q25, q75, iqr_over_median]
      properties:
        name: {$ref: '#/components/schemas/ParamNameEnum'}
        mean: {type: number}
        median: {type: number}
        q25: {type: number}
        q75: {type: number}
        iqr_over_median: {type: [number, 'null'], description: Null when the median is 0.}
    ParamValues:
      type: object
      description: A value per parameter, in its unit.
      propertyNames: {$ref: '#/components/schemas/ParamNameEnum'}
      additionalProperties: {type: number}
    TrackedVisit:
      type: object
      additionalProperties: false
      description: One visit's fit as the tracking views read it.
      required: [measurement_id, fit_id, measured_on, day_label, converged, params, params_bsa_indexed, uncertainty, optimiser_agreement, conventional]
      properties:
        measurement_id: {type: integer}
        fit_id: {type: integer}
        measured_on: {type: [string, 'null']}
        day_label: {type: [string, 'null']}
        converged: {type: boolean, description: 'The fit reached one reproducible minimum (FitConvergence).'}
        params: {$ref: '#/components/schemas/ParamValues'}
        params_bsa_indexed: {$ref: '#/components/schemas/ParamValues'}
        uncertainty:
          type: object
          description: Per free parameter.
          propertyNames: {$ref: '#/components/schemas/ParamNameEnum'}
          additionalProperties: {$ref: '#/components/schemas/ParameterUncertainty'}
        optimiser_agreement:
          type: object
          description: Per free parameter.
          propertyNames: {$ref: '#/components/schemas/ParamNameEnum'}
          additionalProperties: {$ref: '#/components/schemas/Spread'}
        conventional: {$ref: '#/components/schemas/ParamValues'}
        windkessel:
          type: object
          description: The isolated Windkessel's estimates (r_sys, c_ao, z_ao) with their 95 % intervals and labels; absent for fits stored before it existed.
          propertyNames: {type: string, enum: [r_sys, c_ao, z_ao]}
          additionalProperties:
            type: object
            additionalProperties: false
            required: [estimate, ci95, determination]
            properties:
              estimate: {type: number}
              ci95: {oneOf: [{$ref: '#/components/schemas/Interval'}, {type: 'null'}]}
              determination: {$ref: '#/components/schemas/Determination'}
    History:
      type: object
      additionalProperties: false
      required: [participant_id, series]
      properties:
        participant_id: {type: integer}
        series:
          type: array
          description: One series per model, pressure kind and transfer, visits in visit order.
          items:
            type: object
            additionalProperties: false
            required: [model, pressure_kind, transfer, visits]
            properties:
              model: {$ref: '#/components/schemas/ModelName'}
              pressure_kind: {$ref: '#/components/schemas/PressureKindName'}
              transfer: {$ref: '#/components/schemas/SeriesTransfer'}
              visits: {type: array, items: {$ref: '#/components/schemas/TrackedVisit'}}
    ModelName: {type: string, enum: [open, closed]}
    SeriesTransfer:
      type: [string, 'null']
      enum: [radial_to_aortic, brachial_to_aortic, null]
      description: The transfer to central pressure of the series' finger uploads; null for the waveform as recorded. Visits with and without one are separate series.
    PressureKindName: {type: string, enum: [carotid, finger, aortic]}
    ParameterChange:
      type: object
      additionalProperties: false
      required: [delta, change_pct, change_bsa_indexed_pct, se, z, probability_increase, change_median_pct, change_ci95_pct, change_method, minimal_detectable_change, repeatability_sd, resolvable, reasons, conventional_change_pct, windkessel_change_pct]
      properties:
        delta: {type: number, description: Later minus earlier estimate.}
        change_pct: {type: number}
        change_bsa_indexed_pct: {type: [number, 'null']}
        se: {type: [number, 'null'], description: √(se_a² + se_b² + 2·repeatability_sd²).}
        z: {type: [number, 'null'], description: 'The change over its SD in the box''s coordinate (ln θ on a log box): P(increase) = Φ(z).'}
        probability_increase: {type: [number, 'null'], minimum: 0, maximum: 1}
        change_median_pct: {type: [number, 'null']}
        change_ci95_pct: {oneOf: [{$ref: '#/components/schemas/Interval'}, {type: 'null'}], description: 95 % interval of the relative change.}
        change_method: {oneOf: [{type: string, enum: [transformed_normal, posterior]}, {type: 'null'}], description: 'posterior: from the two visits'' reliable posteriors; transformed_normal: each estimate normal in the box''s coordinate.'}
        minimal_detectable_change: {type: [number, 'null'], description: '1.96·√2·s_rep, where the participant has repeated visits.'}
        repeatability_sd: {type: [number, 'null']}
        resolvable: {type: boolean}
        reasons:
          type: array
          items: {type: string, enum: [not_converged, not_determined, within_uncertainty]}
        conventional_change_pct: {type: [number, 'null']}
        windkessel_change_pct: {type: [number, 'null'], description: 'Relative change of the isolated Windkessel''s estimate, %, where both visits have one and neither is not_determined.'}
    Change:
      type: object
      additionalProperties: false
      required: [from_measurement_id, to_measurement_id, parameters]
      properties:
        from_measurement_id: {type: integer}
        to_measurement_id: {type: integer}
        parameters:
          type: object
          propertyNames: {$ref: '#/components/schemas/ParamNameEnum'}
          additionalProperties: {$ref: '#/components/schemas/ParameterChange'}
    Changes:
      type: object
      additionalProperties: false
      required: [participant_id, series]
      properties:
        participant_id: {type: integer}
        series:
          type: array
          items:
            type: object
            additionalProperties: false
            required: [model, pressure_kind, transfer, repeatability, consecutive, from_baseline]
            properties:
              model: {$ref: '#/components/schemas/ModelName'}
              pressure_kind: {$ref: '#/components/schemas/PressureKindName'}
              transfer: {$ref: '#/components/schemas/SeriesTransfer'}
              repeatability:
                type: object
                description: Per parameter with repeated visits on a day.
                propertyNames: {$ref: '#/components/schemas/ParamNameEnum'}
                additionalProperties:
                  type: object
                  additionalProperties: false
                  required: [sd, degrees_of_freedom]
                  properties:
                    sd: {type: number, description: 'Pooled within-day SD, in the parameter''s unit.'}
                    degrees_of_freedom: {type: integer}
              consecutive: {type: array, items: {$ref: '#/components/schemas/Change'}, description: 'Visit k−1 → k.'}
              from_baseline: {type: array, items: {$ref: '#/components/schemas/Change'}, description: 'Visit 1 → k.'}
    CohortQuality:
      type: object
      additionalProperties: false
      description: Counted over every fit of the cohort, before the `estimates` selection.
      required: [fits, unconverged_fits, parameters]
      properties:
        fits: {type: integer}
        unconverged_fits: {type: array, items: {type: integer}, description: Ids of the fits that did not converge.}
        parameters:
          type: array
          items:
            type: object
            additionalProperties: false
            required: [name, estimates, not_determined, weakly_determined, at_bound, untrusted]
            properties:
              name: {$ref: '#/components/schemas/ParamNameEnum'}
              estimates: {type: integer}
              not_determined: {type: integer}
              weakly_determined: {type: integer}
              at_bound: {type: integer}
              untrusted: {type: integer, description: Estimates `trusted` leaves out.}
    Quartiles:
      type: object
      additionalProperties: false
      required: [n, q25, median, q75, iqr_over_median]
      properties:
        n: {type: integer}
        q25: {type: number}
        median: {type: number}
        q75: {type: number}
        iqr_over_median: {type: [number, 'null'], description: Null when the median is 0.}
    Correlation:
      type: object
      additionalProperties: false
      description: Pearson's r, its two-sided p-value and Fisher-z 95 % interval.
      required: [n, r, p, ci95]
      properties:
        n: {type: integer}
        r: {type: number, minimum: -1, maximum: 1}
        p: {type: number, minimum: 0, maximum: 1}
        ci95: {$ref: '#/components/schemas/Interval'}
    Coefficient:
      type: object
      additionalProperties: false
      required: [name, estimate, se, t, p]
      properties:
        name: {type: string, description: A covariate, or `const` for the intercept.}
        estimate: {type: number}
        se: {type: number}
        t: {type: number}
        p: {type: number, minimum: 0, maximum: 1}
    CohortVariability:
      type: object
      additionalProperties: false
      required: [cohort, model, pressure_kind, finger, estimates, quality, participants, visits, parameters]
      properties:
        cohort: {type: string}
        model: {$ref: '#/components/schemas/ModelName'}
        pressure_kind: {$ref: '#/components/schemas/PressureKindName'}
        finger: {type: [string, 'null'], enum: [recorded, central, null], description: 'For finger fits, which waveform; null for other kinds.'}
        estimates: {type: string, enum: [trusted, all]}
        quality: {$ref: '#/components/schemas/CohortQuality'}
        participants: {type: integer, description: Participants with estimates used.}
        visits: {type: integer, description: Visits with estimates used.}
        parameters:
          type: array
          items:
            type: object
            additionalProperties: false
            required: [name, single_visit, multiple_visit, per_participant, population]
            properties:
              name: {$ref: '#/components/schemas/ParamNameEnum'}
              single_visit: {oneOf: [{$ref: '#/components/schemas/Quartiles'}, {type: 'null'}]}
              multiple_visit: {oneOf: [{$ref: '#/components/schemas/Quartiles'}, {type: 'null'}]}
              per_participant:
                type: array
                items:
                  type: object
                  additionalProperties: false
                  required: [participant_id, spread]
                  properties:
                    participant_id: {type: integer}
                    spread: {$ref: '#/components/schemas/Quartiles'}
              population: {oneOf: [{$ref: '#/components/schemas/Quartiles'}, {type: 'null'}]}
    CohortChanges:
      type: object
      additionalProperties: false
      required: [cohort, model, pressure_kind, finger, estimates, quality, participants, visits, parameters]
      properties:
        cohort: {type: string}
        model: {$ref: '#/components/schemas/ModelName'}
        pressure_kind: {$ref: '#/components/schemas/PressureKindName'}
        finger: {type: [string, 'null'], enum: [recorded, central, null], description: 'For finger fits, which waveform; null for other kinds.'}
        estimates: {type: string, enum: [trusted, all]}
        quality: {$ref: '#/components/schemas/CohortQuality'}
        participants: {type: integer, description: Participants with estimates used.}
        visits: {type: integer, description: Visits with estimates used.}
        parameters:
          type: array
          items:
            type: object
            additionalProperties: false
            required: [name, pooled, by_visit_pair, changes_pct, change_probability]
            properties:
              name: {type: string, enum: [c_ao, r_sys, e_max]}
              pooled: {oneOf: [{$ref: '#/components/schemas/Correlation'}, {type: 'null'}]}
              by_visit_pair:
                type: array
                items:
                  type: object
                  additionalProperties: false
                  required: [from, correlation]
                  properties:
                    from: {type: integer, minimum: 1, description: From visit `from` to `from + 1`.}
                    correlation: {$ref: '#/components/schemas/Correlation'}
              changes_pct:
                type: array
                description: 'The pooled changes, %: [model, conventional].'
                items: {$ref: '#/components/schemas/Interval'}
              change_probability:
                type: object
                additionalProperties: false
                description: The model's changes between consecutive visits judged as /changes judges them.
                required: [pairs, increases, decreases, within_uncertainty, not_determined_or_converged, from_posteriors, mean_probability_increase]
                properties:
                  pairs: {type: integer}
                  increases: {type: integer, description: P(increase) > 0.975.}
                  decreases: {type: integer, description: P(increase) < 0.025.}
                  within_uncertainty: {type: integer}
                  not_determined_or_converged: {type: integer}
                  from_posteriors: {type: integer}
                  mean_probability_increase: {type: [number, 'null'], minimum: 0, maximum: 1}
    CohortRegression:
      type: object
      additionalProperties: false
      required: [cohort, model, pressure_kind, finger, estimates, quality, participants, visits, parameters]
      properties:
        cohort: {type: string}
        model: {$ref: '#/components/schemas/ModelName'}
        pressure_kind: {$ref: '#/components/schemas/PressureKindName'}
        finger: {type: [string, 'null'], enum: [recorded, central, null], description: 'For finger fits, which waveform; null for other kinds.'}
        estimates: {type: string, enum: [trusted, all]}
        quality: {$ref: '#/components/schemas/CohortQuality'}
        participants: {type: integer, description: Participants with estimates used.}
        visits: {type: integer, description: Visits with estimates used.}
        parameters:
          type: object
          additionalProperties: false
          required: [parameter, dependent, participants, left_out, fit]
          properties:
            parameter: {$ref: '#/components/schemas/ParamNameEnum'}
            dependent: {type: string, description: What the dependent variable is.}
            participants: {type: array, items: {type: integer}}
            left_out:
              type: array
              items:
                type: object
                additionalProperties: false
                required: [participant_id, reason]
                properties:
                  participant_id: {type: integer}
                  reason: {type: string}
            fit:
              oneOf:
                - type: object
                  title: Ols
                  additionalProperties: false
                  required: [n, coefficients, r2, r2_adjusted, f, f_p, df_residual]
                  properties:
                    n: {type: integer}
                    coefficients: {type: array, items: {$ref: '#/components/schemas/Coefficient'}}
                    r2: {type: number}
                    r2_adjusted: {type: [number, 'null']}
                    f: {type: [number, 'null'], description: Null for a model of the intercept alone.}
                    f_p: {type: [number, 'null'], minimum: 0, maximum: 1}
                    df_residual: {type: integer}
                - type: object
                  title: MixedModel
                  additionalProperties: false
                  required: [n, groups, coefficients, group_variance, residual_variance]
                  properties:
                    n: {type: integer}
                    groups: {type: integer}
                    coefficients: {type: array, items: {$ref: '#/components/schemas/Coefficient'}}
                    group_variance: {type: number}
                    residual_variance: {type: number}
    PairedTest:
      type: object
      additionalProperties: false
      required: [cohort, parameter, b_minus_a, estimates, pairs, pairs_left_out, test]
      properties:
        cohort: {type: string}
        parameter: {$ref: '#/components/schemas/ParamNameEnum'}
        b_minus_a: {type: string, description: What b and a are.}
        estimates: {type: string, enum: [trusted, all]}
        pairs: {type: integer}
        pairs_left_out: {type: integer, description: Pairs with an untrusted estimate.}
        test:
          type: object
          additionalProperties: false
          required: [n, mean_difference, ci95, t, df, p]
          properties:
            n: {type: integer}
            mean_difference: {type: number}
            ci95: {$ref: '#/components/schemas/Interval'}
            t: {type: number}
            df: {type: integer}
            p: {type: number, minimum: 0, maximum: 1}
    Profiles:
      type: object
      additionalProperties: false
      description: |
        Profile likelihood of every free parameter of one fit: the parameter fixed on a
        grid from its estimate to each bound (8 even steps out to three local 95 %
        half-widths, then 5 growing steps; 13 quadratic steps where the local width is
        unknown), the others refitted from the neighbouring point. The cost is the
        visit's likelihood, the same as the fit's (sigma2 = 1: every residual divided by
        its noise SD), so the pointwise 95 % interval is where the profile stays below
        threshold = reference_cost + ½·χ²₁(0.95) and agrees with the fit's ci95 to the
        grid's resolution. determination reads the profile's interval by the fit's
        rule (not_determined when flat or open to both bounds). identifiable: the profile crosses the
        threshold on both sides; practically_non_identifiable: the interval reaches a
        bound (ci95_at_bound); structurally_non_identifiable: the profile rises by less
        than 1/1000 of the threshold wherever the other parameters are off their bounds.
      properties:
        fit_id: {type: integer}
        job_id: {type: integer}
        created_at: {type: string}
        cost: {type: number}
        reference_cost: {type: number, description: The lowest cost seen; below cost when a profile found a better point.}
        sigma2: {type: number}
        chi2_quantile: {type: number}
        threshold: {type: number}
        parameters:
          type: array
          items:
            type: object
            additionalProperties: false
            properties:
              name: {type: string}
              estimate: {type: number}
              bounds: {type: array, items: {type: number}}
              others: {type: array, items: {type: string}}
              ci95: {type: array, items: {type: number}}
              ci95_at_bound: {type: array, items: {type: boolean}}
              identifiability: {type: string, enum: [identifiable, practically_non_identifiable, structurally_non_identifiable]}
              determination: {$ref: '#/components/schemas/Determination'}
              points:
                type: array
                items:
                  type: object
                  additionalProperties: false
                  properties:
                    value: {type: number}
                    cost: {type: [number, 'null']}
                    converged: {type: boolean}
                    others: {type: array, items: {type: number}}
                    others_at_bound: {type: boolean}
    Key:
      type: object
      additionalProperties: false
      description: An API key without its secret.
      properties:
        id: {type: integer}
        role: {type: string, enum: [read, write, admin]}
        label: {type: [string, 'null']}
        created_at: {type: string}
        last_used_at: {type: [string, 'null'], description: 'Last authenticated request, to the minute.'}
        revoked_at: {type: [string, 'null'], description: A revoked key gets 401 from its next request on.}
        cohorts:
          oneOf:
            - {type: array, items: {type: string}, minItems: 1}
            - {type: 'null'}
          description: The cohorts a scoped key reaches, sorted; null for a key that reaches every participant.
    WebhookEventName:
      type: string
      enum: [fit.succeeded, fit.failed, profile.succeeded, profile.failed, posterior.succeeded, posterior.failed, analysis.succeeded, analysis.failed]
      description: A job of a kind (fit, profile, posterior, analysis = sensitivity or SSRM study) that ended one way.
    Webhook:
      type: object
      additionalProperties: false
      description: A receiver of job events, without its secret.
      required: [id, url, events, cohort, description, created_at, key_id, deliveries]
      properties:
        id: {type: integer}
        url: {type: string}
        events: {type: array, items: {$ref: '#/components/schemas/WebhookEventName'}, minItems: 1}
        cohort: {type: [string, 'null'], description: Only events of participants in this cohort; null for every event named.}
        description: {type: [string, 'null']}
        created_at: {type: string}
        key_id: {type: integer, description: The key that made it.}
        deliveries: {type: string, description: The path of its deliveries.}
    NewWebhook:
      type: object
      additionalProperties: false
      description: A new webhook with its signing `secret`, shown only here.
      required: [id, url, events, cohort, description, created_at, key_id, deliveries, secret]
      properties:
        id: {type: integer}
        url: {type: string}
        events: {type: array, items: {$ref: '#/components/schemas/WebhookEventName'}, minItems: 1}
        cohort: {type: [string, 'null']}
        description: {type: [string, 'null']}
        created_at: {type: string}
        key_id: {type: integer}
        deliveries: {type: string}
        secret: {type: string, pattern: '^whsec_[A-Za-z0-9+/]{43}=$', description: 'Standard Webhooks signing secret: whsec_ and 32 bytes in base64.'}
    WebhookEvent:
      type: object
      additionalProperties: false
      description: |
        The body of a delivery, sent as `POST` with `Content-Type: application/json`
        and the Standard Webhooks headers `webhook-id` (the event's id, the same on
        every attempt), `webhook-timestamp` (Unix seconds of the attempt) and
        `webhook-signature` (`v1,` and the base64 HMAC-SHA256, keyed by the secret's
        decoded bytes, of `{webhook-id}.{webhook-timestamp}.{body}`). Ids and paths
        only: no health data.
      required: [type, timestamp, data]
      properties:
        type: {$ref: '#/components/schemas/WebhookEventName'}
        timestamp: {type: string, description: When the job ended (UTC RFC 3339).}
        data:
          type: object
          additionalProperties: false
          required: [job_id, kind, job_url, participant_id, measurement_id, fit_id, url]
          properties:
            job_id: {type: integer}
            kind: {type: string, enum: [fit, profile, posterior, sensitivity, ssrm]}
            job_url: {type: string}
            participant_id: {type: [integer, 'null']}
            measurement_id: {type: [integer, 'null']}
            fit_id: {type: [integer, 'null']}
            url: {type: string, description: 'What to read: the fit, its profiles or posterior, or the analysis; the job for a failed one.'}
    WebhookAttempt:
      type: object
      additionalProperties: false
      required: [attempt, at, status, error, response, duration_ms]
      properties:
        attempt: {type: integer, minimum: 1}
        at: {type: string}
        status: {type: [integer, 'null'], description: The receiver's HTTP status; null when no answer came.}
        error: {type: [string, 'null'], description: Why the attempt did not deliver.}
        response: {type: [string, 'null'], description: The first KiB of the answer's body.}
        duration_ms: {type: integer}
    WebhookDelivery:
      type: object
      additionalProperties: false
      required: [id, webhook_id, event_id, event, state, attempts, next_attempt_at, created_at, finished_at, payload, attempt_log, retry]
      properties:
        id: {type: integer}
        webhook_id: {type: integer}
        event_id: {type: string, description: The webhook-id header.}
        event: {$ref: '#/components/schemas/WebhookEventName'}
        state: {type: string, enum: [pending, delivered, failed]}
        attempts: {type: integer, minimum: 0}
        next_attempt_at: {type: [string, 'null'], description: When a pending delivery is next tried.}
        created_at: {type: string}
        finished_at: {type: [string, 'null'], description: When it was delivered or given up.}
        payload: {$ref: '#/components/schemas/WebhookEvent'}
        attempt_log: {type: array, items: {$ref: '#/components/schemas/WebhookAttempt'}}
        retry: {type: string, description: The path that delivers it again.}
    FhirQuantity:
      type: object
      additionalProperties: false
      required: [value, unit, system, code]
      properties:
        value: {type: number}
        unit: {type: string}
        system: {const: 'http://unitsofmeasure.org'}
        code: {type: string, description: The UCUM code.}
    FhirCoding:
      type: object
      additionalProperties: false
      required: [system, code]
      properties:
        system: {type: string}
        code: {type: string}
        display: {type: string}
    FhirCodeableConcept:
      type: object
      additionalProperties: false
      required: [coding]
      properties:
        coding: {type: array, minItems: 1, items: {$ref: '#/components/schemas/FhirCoding'}}
        text: {type: string}
    FhirIdentifier:
      type: object
      additionalProperties: false
      required: [system, value]
      properties:
        system: {type: string}
        value: {type: string}
    FhirFitObservation:
      type: object
      additionalProperties: false
      description: A FHIR R4 Observation of hemotwin's profile (valid against the FHIR R4 JSON schema, tests/service/fhir.rs).
      required: [resourceType, id, identifier, status, code, subject, issued, method, derivedFrom, component]
      properties:
        resourceType: {const: Observation}
        id: {type: string}
        identifier: {type: array, items: {$ref: '#/components/schemas/FhirIdentifier'}}
        status: {const: final}
        code: {$ref: '#/components/schemas/FhirCodeableConcept'}
        subject:
          type: object
          additionalProperties: false
          required: [identifier]
          properties:
            identifier: {$ref: '#/components/schemas/FhirIdentifier'}
        effectiveDateTime: {type: string, description: The visit's date, where it has one.}
        issued: {type: string}
        method: {$ref: '#/components/schemas/FhirCodeableConcept'}
        derivedFrom:
          type: array
          items:
            type: object
            additionalProperties: false
            required: [identifier]
            properties:
              identifier: {$ref: '#/components/schemas/FhirIdentifier'}
              display: {type: string}
        component:
          type: array
          minItems: 1
          items:
            type: object
            additionalProperties: false
            required: [code, valueQuantity, interpretation]
            properties:
              code: {$ref: '#/components/schemas/FhirCodeableConcept'}
              valueQuantity: {$ref: '#/components/schemas/FhirQuantity'}
              interpretation: {type: array, minItems: 1, maxItems: 1, items: {$ref: '#/components/schemas/FhirCodeableConcept'}}
              extension:
                type: array
                items:
                  type: object
                  additionalProperties: false
                  required: [url, valueRange]
                  properties:
                    url: {const: 'urn:hemotwin:fhir:StructureDefinition/interval-95'}
                    valueRange:
                      type: object
                      additionalProperties: false
                      required: [low, high]
                      properties:
                        low: {$ref: '#/components/schemas/FhirQuantity'}
                        high: {$ref: '#/components/schemas/FhirQuantity'}
    AuditEvent:
      type: object
      additionalProperties: false
      required: [id, at, key_id, method, route, resource_id, participant_id, cohort, status, request_id]
      properties:
        id: {type: integer, description: The cursor.}
        at: {type: string, description: 'When the entry was written (within a second of the answer), UTC RFC 3339.'}
        key_id: {type: integer}
        method: {type: string}
        route: {type: string, description: 'The route template, e.g. /v1/participants/{id}/history.'}
        resource_id: {type: [integer, 'null'], description: The id in the route.}
        participant_id: {type: [integer, 'null'], description: The participant the request concerns, where the route names one.}
        cohort: {type: [string, 'null'], description: The cohort of a cohort route.}
        status: {type: integer}
        request_id: {type: string, description: The x-request-id of the answer.}
    NewKey:
      type: object
      additionalProperties: false
      description: A new API key with its secret `token`, shown only here.
      required: [id, role, label, created_at, token]
      properties:
        id: {type: integer}
        role: {type: string, enum: [read, write, admin]}
        label: {type: [string, 'null']}
        created_at: {type: string}
        last_used_at: {type: [string, 'null']}
        revoked_at: {type: [string, 'null']}
        cohorts:
          oneOf:
            - {type: array, items: {type: string}, minItems: 1}
            - {type: 'null'}
          description: The cohorts a scoped key reaches, sorted; null for a key that reaches every participant.
        token: {type: string, description: 'The secret (ht_…); send as Authorization: Bearer.'}
    SimulationParams:
      type: object
      additionalProperties: false
      required: [c_ao, e_max, e_min, r_mv, r_sys, period, t_peak, z_ao]
      description: |
        The parameters POST /v1/simulate accepts: paper 2's box for an adult (Table 6),
        widened to round numbers. c_sv and v_tot are needed by the closed loop only.
        e_min < e_max and t_peak < period.
      properties:
        c_ao: {type: number, minimum: 0.1, maximum: 3, description: mL/mmHg}
        c_sv: {type: number, minimum: 1, maximum: 90, description: mL/mmHg}
        e_max: {type: number, minimum: 0.5, maximum: 10, description: mmHg/mL}
        e_min: {type: number, minimum: 0.01, maximum: 0.2, description: mmHg/mL}
        r_mv: {type: number, minimum: 0.001, maximum: 0.1, description: mmHg·s/mL}
        r_sys: {type: number, minimum: 0.3, maximum: 3, description: mmHg·s/mL}
        period: {type: number, minimum: 0.3, maximum: 2, description: s}
        t_peak: {type: number, minimum: 0.1, maximum: 0.5, description: s}
        v_tot: {type: number, minimum: 150, maximum: 1500, description: mL}
        z_ao: {type: number, minimum: 0.001, maximum: 0.2, description: mmHg·s/mL}
    Prior:
      description: A parameter's prior, truncated to its box. uniform is uniform on the box in its own coordinate (θ, or ln θ where the box spans a decade or more); normal is N(mean, sd²) on θ.
      oneOf:
        - type: object
          additionalProperties: false
          required: [kind]
          properties:
            kind: {type: string, enum: [uniform]}
        - type: object
          additionalProperties: false
          required: [kind, mean, sd]
          properties:
            kind: {type: string, enum: [normal]}
            mean: {type: number}
            sd: {type: number, exclusiveMinimum: 0}
    PosteriorRequest:
      type: object
      additionalProperties: false
      description: The sampler's settings; each one left out takes the model's default (4 chains; open loop 100 warm-up iterations and at most 400 draws per chain, closed loop 300 and 500, stopping as soon as the run is reliable; seed 0; every prior uniform).
      properties:
        chains: {type: integer, minimum: 2, maximum: 8}
        warmup: {type: integer, minimum: 10, maximum: 5000}
        draws: {type: integer, minimum: 4, maximum: 5000, description: Draws per chain after warm-up, at most.}
        stop_when_reliable: {type: boolean, description: 'Stop as soon as the draws make a reliable run, looked at after 100 draws per chain and then every 50 (default true); false makes every draw asked for.'}
        seed: {type: integer, minimum: 0, maximum: 9223372036854775807}
        priors:
          type: object
          description: A prior per free parameter of the fit (a parameter the fit does not free is 422); the others uniform.
          propertyNames: {$ref: '#/components/schemas/ParamNameEnum'}
          additionalProperties: {$ref: '#/components/schemas/Prior'}
    Diagnostics:
      type: [object, 'null']
      description: Rank-normalised split-R̂ and bulk and tail ESS (Vehtari et al. 2021, as ArviZ computes them); null where the chains cannot be judged (every draw one value, or chains stuck apart).
      additionalProperties: false
      required: [r_hat, ess_bulk, ess_tail]
      properties:
        r_hat: {type: number}
        ess_bulk: {type: number}
        ess_tail: {type: number}
    Posterior:
      type: object
      additionalProperties: false
      description: |
        The posterior of a fit (docs/posterior.md): the fit's likelihood times the priors,
        sampled by NUTS in unconstrained coordinates, so every draw and credible interval
        lies inside the box. sampler.reliable is false (with problems in words) when a
        transition diverged, an R̂ exceeds 1.01 or an ESS is under 400; such a run is
        not used by the label or by changes. determination is the fit's rule applied to
        the credible interval, capped by the contraction (below 0.8 not_determined,
        below 0.95 at most weakly_determined). The same seed gives the same draws.
      required: [fit_id, job_id, created_at, parameters, sampler, draws]
      properties:
        fit_id: {type: integer}
        job_id: {type: integer}
        created_at: {type: string}
        parameters:
          type: array
          items:
            type: object
            additionalProperties: false
            required: [name, prior, bounds, log_scale, median, mean, sd, ci95, contraction, diagnostics, determination]
            properties:
              name: {$ref: '#/components/schemas/ParamNameEnum'}
              prior: {$ref: '#/components/schemas/Prior'}
              bounds: {type: array, items: {type: number}, minItems: 2, maxItems: 2}
              log_scale: {type: boolean}
              median: {type: number}
              mean: {type: number}
              sd: {type: number}
              ci95: {type: array, items: {type: number}, minItems: 2, maxItems: 2, description: 2.5 % and 97.5 % quantiles of the draws.}
              contraction: {type: number, description: '1 − var_post/var_prior in the box''s coordinate.'}
              diagnostics: {$ref: '#/components/schemas/Diagnostics'}
              determination: {type: string, enum: [not_determined, weakly_determined, determined]}
        sampler:
          type: object
          additionalProperties: false
          required: [method, chains, warmup, draws, seed, divergences, step_size, mean_tree_depth, max_tree_depth, max_depth_hits, gradients, max_r_hat, min_ess_bulk, min_ess_tail, reliable, problems]
          properties:
            method: {type: string}
            chains: {type: integer}
            warmup: {type: integer}
            draws: {type: integer, description: Draws per chain made (at most the draws asked for).}
            stopped_early: {type: boolean, description: 'The chains stopped before the draws asked for, at the first look (after 100 draws per chain, then every 50) where the run was reliable; absent from posteriors stored before runs could stop early.'}
            seed: {type: integer}
            divergences: {type: integer}
            step_size: {type: array, items: {type: number}}
            mean_tree_depth: {type: number}
            max_tree_depth: {type: integer}
            max_depth_hits: {type: integer}
            gradients: {type: integer}
            max_r_hat: {type: number}
            min_ess_bulk: {type: number}
            min_ess_tail: {type: number}
            reliable: {type: boolean}
            problems: {type: array, items: {type: string}}
        draws:
          type: object
          additionalProperties: false
          required: [seed, thin, names, chain, values]
          description: The draws, thinned evenly to at most 1000, for a platform to propagate.
          properties:
            seed: {type: integer}
            thin: {type: integer}
            names: {type: array, items: {$ref: '#/components/schemas/ParamNameEnum'}}
            chain: {type: array, items: {type: integer}}
            values: {type: array, items: {type: array, items: {type: number}}}
        predictive:
          type: object
          additionalProperties: false
          required: [t, pressure, flow, draws]
          description: |
            Posterior predictive bands (docs/posterior.md): the model's pressure and flow
            simulated at up to 200 of the draws, as pointwise 2.5, 25, 50, 75 and 97.5 %
            quantiles beside the measured samples. They show the parameters' uncertainty,
            not new noisy measurements. Absent from posteriors stored before they existed.
          properties:
            t: {type: array, items: {type: number}, description: Sample times since the aortic valve opens, s.}
            pressure: {$ref: '#/components/schemas/PredictiveBand'}
            flow: {$ref: '#/components/schemas/PredictiveBand'}
            draws: {type: integer, description: Draws simulated.}
    PredictiveBand:
      type: object
      additionalProperties: false
      required: [measured, quantiles]
      properties:
        measured: {type: array, items: {type: number}}
        quantiles:
          type: array
          minItems: 5
          maxItems: 5
          description: The 2.5, 25, 50, 75 and 97.5 % quantiles, each one value per sample.
          items: {type: array, items: {type: number}}
    ParamNameEnum: {type: string, enum: [c_ao, c_sv, e_max, e_min, r_mv, r_sys, period, t_peak, v_tot, z_ao]}
    ParamChange:
      description: A value (number, the parameter's unit) or a relative change (string, e.g. "-10%").
      oneOf:
        - {type: number}
        - {type: string, pattern: '^ *[+-]?([0-9]{1,15}(\.[0-9]{0,15})?|\.[0-9]{1,15})([eE][+-]?[0-9]{1,2})? *% *$'}
    ParamChangeText:
      type: string
      description: A value (e.g. 1.5) or a relative change (e.g. -10%), spaces allowed around the number and the sign; at most 15 digits before and after the point and a two-digit exponent, so every value the pattern allows is a finite number.
      pattern: '^ *[+-]?([0-9]{1,15}(\.[0-9]{0,15})?|\.[0-9]{1,15})([eE][+-]?[0-9]{1,2})? *%? *$'
    WhatIf:
      type: object
      additionalProperties: false
      properties:
        model: {type: string, enum: [open, closed]}
        changes: {type: object}
        fitted:
          type: object
          additionalProperties: false
          description: The fitted twin, its params and its simulation.
          properties:
            params: {$ref: '#/components/schemas/Params'}
            simulation: {$ref: '#/components/schemas/Simulation'}
        modified:
          type: object
          additionalProperties: false
          description: The twin with the changes.
          properties:
            params: {$ref: '#/components/schemas/Params'}
            simulation: {$ref: '#/components/schemas/Simulation'}
        fit:
          type: object
          additionalProperties: false
          description: How far the fitted twin can be trusted; a what-if inherits its fit's doubts (the picture says so too).
          properties:
            converged: {type: boolean}
            not_determined: {type: array, items: {type: string}, description: Fitted parameters the data do not determine (their values are assumptions).}
            at_bound: {type: array, items: {type: string}, description: Of those, the ones on a bound of their box.}
        indices:
          type: object
          description: 'Per clinical index (p_sys, p_dia, pp, map, sv, q_max, co, mvp, stroke_work, edv, esv, ef, sv_flow): fitted, modified, change_pct.'
          additionalProperties:
            type: object
            additionalProperties: false
            properties:
              fitted: {type: number}
              modified: {type: number}
              change_pct: {type: number}
    Simulation:
      type: object
      additionalProperties: false
      description: |
        One periodic cycle at the sample times with clinical indices. `convergence` says
        how the periodic state was reached: method, integrated cycles, the periodicity
        residual of the reported cycle, its integrator steps, and `linearised` (always
        false here: only fits may end on a Newton step applied to first order).
      required: [circulation, t, t_offset, p_ao, q_ao, p_lv, v_lv, p_sa, p_sv, indices, convergence, initial_state]
      properties:
        circulation: {$ref: '#/components/schemas/ModelName'}
        t: {type: array, items: {type: number}, description: 'Sample times since the alignment origin, s.'}
        t_offset: {type: number, description: 'Time of the alignment origin after the cycle start, s.'}
        p_ao: {type: array, items: {type: number}, description: 'Aortic pressure, mmHg.'}
        q_ao: {type: array, items: {type: number}, description: 'Aortic flow, mL/s.'}
        p_lv: {type: array, items: {type: number}, description: 'LV pressure, mmHg.'}
        v_lv: {type: array, items: {type: number}, description: 'LV stressed volume, mL.'}
        p_sa: {type: array, items: {type: number}, description: 'Arterial pressure, mmHg.'}
        p_sv: {type: array, items: {type: number}, description: 'Venous pressure, mmHg.'}
        indices: {$ref: '#/components/schemas/Indices'}
        convergence:
          type: object
          additionalProperties: false
          required: [method, cycles, residual, steps, linearised]
          properties:
            method: {type: string, enum: [newton, cycles]}
            cycles: {type: integer}
            residual: {type: number}
            steps: {type: integer}
            linearised: {type: boolean}
        initial_state:
          type: array
          description: '[V_sa, V_sv, V_lv] at the cycle start, mL.'
          items: {type: number}
          minItems: 3
          maxItems: 3
security:
  - apiKey: []
paths:
  /healthz:
    get:
      summary: Liveness.
      security: []
      responses:
        '200': {description: ok}
  /readyz:
    get:
      summary: Readiness (the database answers within 2 s).
      description: |
        For load balancers in front of API replicas: 503 while this process cannot reach
        its database (a PostgreSQL server down or unreachable, a SQLite file gone), 200
        again as soon as it can.
      security: []
      responses:
        '200': {description: ready}
        '503': {description: database unavailable}
  /metrics:
    get:
      summary: Prometheus metrics of this process (OpenMetrics text).
      description: |
        Request latency histograms per route template and status class, job queue wait
        and run time histograms per job kind and model, finished jobs by outcome, fits
        completed, lease renewals and expiries, and the queue depth.
      security: []
      responses:
        '200':
          description: OpenMetrics text.
          content:
            application/openmetrics-text: {}
  /openapi.yaml:
    get:
      summary: This document.
      security: []
      responses:
        '200': {description: the API description}
  /v1/participants:
    get:
      summary: List participants.
      parameters:
        - $ref: '#/components/parameters/After'
        - $ref: '#/components/parameters/Limit'
        - $ref: '#/components/parameters/UpdatedSince'
        - {name: cohort, in: query, schema: {type: string}}
      responses:
        '200':
          description: A page.
          content:
            application/json:
              schema:
                type: object
                additionalProperties: false
                properties:
                  items: {type: array, items: {$ref: '#/components/schemas/Participant'}}
                  next_after: {type: integer}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '422': {$ref: '#/components/responses/Unprocessable'}
    post:
      summary: Create a participant.
      parameters:
        - $ref: '#/components/parameters/IdempotencyKey'
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: '#/components/schemas/ParticipantInput'}
      responses:
        '201':
          description: Created; Location names it.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Participant'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404':
          description: A retry (same Idempotency-Key and body) of a create whose participant has since been deleted.
          content:
            application/problem+json:
              schema: {$ref: '#/components/schemas/Problem'}
        '409': {$ref: '#/components/responses/Conflict'}
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '422': {$ref: '#/components/responses/Unprocessable'}
        '429': {$ref: '#/components/responses/TooManyRequests'}
  /v1/participants/{id}:
    parameters:
      - $ref: '#/components/parameters/Id'
    get:
      summary: One participant.
      parameters:
        - $ref: '#/components/parameters/IfNoneMatch'
      responses:
        '200':
          description: The participant (with ETag).
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Participant'}
        '304': {$ref: '#/components/responses/NotModified'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
    patch:
      summary: Change some fields.
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: '#/components/schemas/ParticipantPatch'}
      responses:
        '200':
          description: The changed participant.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Participant'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
        '409': {$ref: '#/components/responses/Conflict'}
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '422': {$ref: '#/components/responses/Unprocessable'}
        '429': {$ref: '#/components/responses/TooManyRequests'}
    delete:
      summary: Delete the participant with every visit, job and fit.
      responses:
        '204': {description: Deleted.}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
        '429': {$ref: '#/components/responses/TooManyRequests'}
  /v1/participants/{id}/measurements:
    parameters:
      - $ref: '#/components/parameters/Id'
    get:
      summary: The participant's measurements.
      parameters:
        - $ref: '#/components/parameters/After'
        - $ref: '#/components/parameters/Limit'
        - $ref: '#/components/parameters/UpdatedSince'
      responses:
        '200':
          description: A page.
          content:
            application/json:
              schema:
                type: object
                additionalProperties: false
                properties:
                  items: {type: array, items: {$ref: '#/components/schemas/MeasurementSummary'}}
                  next_after: {type: integer}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
        '422': {$ref: '#/components/responses/Unprocessable'}
    post:
      summary: Upload one visit and queue its fits.
      parameters:
        - $ref: '#/components/parameters/IdempotencyKey'
      description: |
        JSON, or `multipart/form-data` with a `metadata` part (the JSON fields without
        `pressure` and `flow`, plus `pressure_kind`) and the recordings: one CSV file
        part per signal, `pressure` and `flow` (a header naming `time_s` and the signal
        column; no empty cells), or a WFDB record, its header as `wfdb_header` and each
        signal file as a `wfdb_dat` part (repeated for a record of several files) whose
        file name is the one the header gives, with the metadata naming the signals by
        their descriptions in `pressure_signal` and `flow_signal` (docs/formats.md).
        Or a `fhir` part: a FHIR R4 Bundle of Observations (or one Observation with
        components) giving the waveforms as valueSampledData and SBP (LOINC 8480-6), DBP
        (8462-4), stroke volume and, optionally, weight (29463-7) and the date
        (effectiveDateTime) in UCUM units; the metadata then gives the rest
        (pressure_kind, bp_source, sv_source, …) but not what the FHIR part gives, and
        the observations' subject must be this participant's external_id
        (docs/formats.md, "FHIR in").
        CSV errors name the part and the row; WFDB errors the part and what is wrong
        (units, format, gaps, missing files or signals, multi-segment records); FHIR
        errors the element (`fhir.entry[2].resource.valueQuantity.code`).
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: '#/components/schemas/MeasurementInput'}
          multipart/form-data:
            schema:
              type: object
              additionalProperties: false
              required: [metadata]
              properties:
                metadata: {type: string, description: 'JSON object: the MeasurementInput fields without the signals, plus pressure_kind (and, with a WFDB record, pressure_signal and flow_signal).'}
                pressure: {type: string, format: binary, description: CSV recording (with flow).}
                flow: {type: string, format: binary, description: CSV recording (with pressure).}
                wfdb_header: {type: string, format: binary, description: 'WFDB header (.hea), instead of the CSV parts.'}
                wfdb_dat: {type: string, format: binary, description: 'A WFDB signal file (.dat) named as in the header; repeat the part for each file.'}
                fhir: {type: string, format: binary, description: 'FHIR R4 Bundle of Observations or one Observation (application/fhir+json), instead of the CSV parts or a WFDB record.'}
      responses:
        '201':
          description: Stored; Location names the measurement, `jobs` the queued fits.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Measurement'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '422': {$ref: '#/components/responses/Unprocessable'}
        '429': {$ref: '#/components/responses/TooManyRequests'}
        '503': {$ref: '#/components/responses/QueueFull'}
  /v1/participants/{id}/history:
    parameters:
      - $ref: '#/components/parameters/Id'
    get:
      summary: Parameter history by visit, per model and pressure kind.
      description: |
        The ETag comes from a version of the participant's data (raised whenever a
        measurement or fit is added or removed or the participant changes): a matching
        If-None-Match gets 304 after one indexed read. The same holds for changes and
        trend.svg.
      parameters:
        - $ref: '#/components/parameters/Model'
        - $ref: '#/components/parameters/PressureKind'
        - $ref: '#/components/parameters/Finger'
        - $ref: '#/components/parameters/IfNoneMatch'
      responses:
        '200':
          description: Series of visits with estimates, uncertainty, convergence, optimiser agreement and conventional estimates.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/History'}
        '304': {$ref: '#/components/responses/NotModified'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
        '422': {$ref: '#/components/responses/Unprocessable'}
  /v1/participants/{id}/changes:
    parameters:
      - $ref: '#/components/parameters/Id'
    get:
      summary: Changes between visits, consecutive and from baseline.
      description: |
        Per parameter (schema ParameterChange): Δ, relative change (%), raw and
        BSA-indexed, its standard error se(Δ) = √(se_a² + se_b² + 2·s_rep²) and z = Δ/se.
        `resolvable` only when both fits converged, the data determine the parameter
        (at least weakly) in both (`determination` not `not_determined`), and
        |Δ| > 1.96·se(Δ); otherwise
        `reasons` lists what failed. s_rep is the pooled within-day standard deviation
        of the participant's repeated visits (same measured_on, or day_label without a
        date), reported per parameter in `repeatability`. Also the change of the
        conventional estimate where there is one.
      parameters:
        - $ref: '#/components/parameters/Model'
        - $ref: '#/components/parameters/PressureKind'
        - $ref: '#/components/parameters/Finger'
        - $ref: '#/components/parameters/IfNoneMatch'
      responses:
        '200':
          description: Changes per series.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Changes'}
        '304': {$ref: '#/components/responses/NotModified'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
        '422': {$ref: '#/components/responses/Unprocessable'}
  /v1/measurements/{id}:
    parameters:
      - $ref: '#/components/parameters/Id'
    get:
      summary: One measurement.
      parameters:
        - $ref: '#/components/parameters/IfNoneMatch'
      responses:
        '200':
          description: The measurement (with ETag).
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Measurement'}
        '304': {$ref: '#/components/responses/NotModified'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
  /v1/audit:
    get:
      summary: The audit trail (admin).
      description: |
        One entry per authenticated /v1 request, answered or refused with 403 or 429
        (requests without a valid key get 401 and no entry): when it was written, the
        key, method, route template, the id the route names, the participant it
        concerns (directly, or by its measurement, fit or job; the one a create made),
        the cohort of a cohort route, the status and the request id. Never a body, a
        query value or a secret. Entries are append-only and kept for
        `--audit-retention-days` (default 2190, six years). A participant's deletion
        leaves its entry (a DELETE of its route with status 204), and the trail holds no
        personal data but ids. A request the client abandoned is recorded with 499.
        This process's own requests before this one are always included; on several
        replicas an entry may commit late with a lower id, so a reader following the
        cursor re-reads the last few seconds with `since` (docs/operations.md).
      parameters:
        - $ref: '#/components/parameters/After'
        - $ref: '#/components/parameters/Limit'
        - {name: participant_id, in: query, schema: {type: integer, minimum: 1, maximum: 9223372036854775807}}
        - {name: key_id, in: query, schema: {type: integer, minimum: 1, maximum: 9223372036854775807}}
        - {name: since, in: query, description: 'Entries at or after this RFC 3339 UTC time.', schema: {type: string, pattern: '^[0-9]{4}-(0[1-9]|1[0-2])-(0[1-9]|[12][0-9]|3[01])T([01][0-9]|2[0-3]):[0-5][0-9]:[0-5][0-9](\.[0-9]+)?Z$'}}
        - {name: until, in: query, description: 'Entries before this RFC 3339 UTC time.', schema: {type: string, pattern: '^[0-9]{4}-(0[1-9]|1[0-2])-(0[1-9]|[12][0-9]|3[01])T([01][0-9]|2[0-3]):[0-5][0-9]:[0-5][0-9](\.[0-9]+)?Z$'}}
      responses:
        '200':
          description: A page of entries, oldest first.
          content:
            application/json:
              schema:
                type: object
                additionalProperties: false
                required: [items]
                properties:
                  items: {type: array, items: {$ref: '#/components/schemas/AuditEvent'}}
                  next_after: {type: integer}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '422': {$ref: '#/components/responses/Unprocessable'}
  /v1/jobs:
    get:
      summary: List jobs.
      parameters:
        - $ref: '#/components/parameters/After'
        - $ref: '#/components/parameters/Limit'
        - $ref: '#/components/parameters/UpdatedSince'
        - {name: state, in: query, schema: {type: string, enum: [queued, running, succeeded, failed, cancelled]}}
        - {name: kind, in: query, schema: {type: string, enum: [fit, profile, posterior, sensitivity, ssrm]}}
        - {name: measurement_id, in: query, schema: {type: integer, minimum: 1, maximum: 9223372036854775807}}
      responses:
        '200':
          description: A page.
          content:
            application/json:
              schema:
                type: object
                additionalProperties: false
                properties:
                  items: {type: array, items: {$ref: '#/components/schemas/Job'}}
                  next_after: {type: integer}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '422': {$ref: '#/components/responses/Unprocessable'}
  /v1/jobs/{id}:
    parameters:
      - $ref: '#/components/parameters/Id'
    get:
      summary: One job with state and progress.
      parameters:
        - $ref: '#/components/parameters/IfNoneMatch'
      responses:
        '200':
          description: The job (with ETag).
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Job'}
        '304': {$ref: '#/components/responses/NotModified'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
    delete:
      summary: Cancel a queued or running job (a finished one is returned unchanged); the job stays readable, with state cancelled.
      responses:
        '200':
          description: The job.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Job'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
        '429': {$ref: '#/components/responses/TooManyRequests'}
  /v1/fits/{id}:
    parameters:
      - $ref: '#/components/parameters/Id'
    get:
      summary: One fit result.
      parameters:
        - $ref: '#/components/parameters/IfNoneMatch'
      responses:
        '200':
          description: The fit (with ETag).
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Fit'}
        '304': {$ref: '#/components/responses/NotModified'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
  /v1/fits/{id}/plot.svg:
    parameters:
      - $ref: '#/components/parameters/Id'
    get:
      summary: Measured and fitted pressure and flow over the cycle, with the clinical indices (SVG).
      responses:
        '200':
          description: The picture.
          content:
            image/svg+xml: {}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
  /v1/fits/{id}/fhir:
    parameters:
      - $ref: '#/components/parameters/Id'
    get:
      summary: The fit as an HL7 FHIR R4 Observation (application/fhir+json).
      description: |
        One component per parameter of the fit's model: the estimate as a UCUM
        Quantity, the 95 % interval in the extension
        `urn:hemotwin:fhir:StructureDefinition/interval-95` (a Range; absent where the
        fit has none, e.g. for a parameter held fixed), and how well the data determine
        it as `interpretation` (system `urn:hemotwin:fhir:determination`: determined,
        weakly_determined, not_determined, fixed; the newest reliable posterior's label
        where there is one). `subject` names the participant by external id,
        `derivedFrom` the measurement, `method` the model (docs/formats.md, "FHIR").
      parameters:
        - $ref: '#/components/parameters/IfNoneMatch'
      responses:
        '200':
          description: The Observation.
          headers:
            ETag: {schema: {type: string}}
          content:
            application/fhir+json:
              schema: {$ref: '#/components/schemas/FhirFitObservation'}
        '304': {$ref: '#/components/responses/NotModified'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
  /v1/fits/{id}/profiles:
    parameters:
      - $ref: '#/components/parameters/Id'
    post:
      summary: Queue the profile likelihoods of every free parameter of a fit.
      description: |
        One job (kind profile) that refits the other parameters at 26 points per free
        parameter; progress as for fit jobs. A profile job already queued or running for
        this fit is returned instead of a second one. About 0.3 s for a closed-loop
        visit on 2 cores.
      responses:
        '202':
          description: The job (Location points to it).
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Job'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
        '429': {$ref: '#/components/responses/TooManyRequests'}
        '503': {$ref: '#/components/responses/QueueFull'}
    get:
      summary: The newest profiles of a fit.
      parameters:
        - $ref: '#/components/parameters/IfNoneMatch'
      responses:
        '200':
          description: The profiles (with ETag).
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Profiles'}
        '304': {$ref: '#/components/responses/NotModified'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
  /v1/fits/{id}/profiles.svg:
    parameters:
      - $ref: '#/components/parameters/Id'
    get:
      summary: One panel per parameter, the profile with its 95 % threshold (SVG).
      responses:
        '200':
          description: The picture.
          content:
            image/svg+xml: {}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
  /v1/fits/{id}/posterior:
    parameters:
      - $ref: '#/components/parameters/Id'
    post:
      summary: Queue the posterior of a fit (NUTS on its likelihood).
      description: |
        One job (kind posterior) that samples the posterior of the fit's free parameters;
        progress counts the sampler's iterations. A posterior job already queued or
        running for this fit is returned instead of a second one. About 0.5 s for an
        open-loop visit on 2 cores; the closed loop's chains do not yet mix reliably
        (its report says so). Send {} for the defaults.
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: '#/components/schemas/PosteriorRequest'}
      responses:
        '202':
          description: The job (Location points to it).
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Job'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '422': {$ref: '#/components/responses/Unprocessable'}
        '429': {$ref: '#/components/responses/TooManyRequests'}
        '503': {$ref: '#/components/responses/QueueFull'}
    get:
      summary: The newest posterior of a fit.
      parameters:
        - $ref: '#/components/parameters/IfNoneMatch'
      responses:
        '200':
          description: The posterior (with ETag).
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Posterior'}
        '304': {$ref: '#/components/responses/NotModified'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
  /v1/fits/{id}/posterior.svg:
    parameters:
      - $ref: '#/components/parameters/Id'
    get:
      summary: One panel per parameter, its marginal posterior with median and 95 % credible interval (SVG).
      responses:
        '200':
          description: The picture.
          content:
            image/svg+xml: {}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
  /v1/fits/{id}/simulate:
    parameters:
      - $ref: '#/components/parameters/Id'
    post:
      summary: What-if on the fit's personalised twin.
      description: |
        The fitted parameters with some of them changed, each set to a value (a JSON
        number, in the parameter's unit) or changed relatively (a string such as
        "-10%"), simulated next to the fitted twin from the cycle start, with every
        clinical index of both and its change. Nothing is stored. A change must name a
        parameter of the fit's model and leave a valid set (positive values, E_min <
        E_max, t_peak < period) with a periodic steady state; otherwise 422 names it.
      requestBody:
        required: true
        content:
          application/json:
            schema:
              type: object
              additionalProperties: false
              required: [changes]
              properties:
                changes:
                  type: object
                  propertyNames: {$ref: '#/components/schemas/ParamNameEnum'}
                  additionalProperties: {$ref: '#/components/schemas/ParamChange'}
                points: {type: integer, minimum: 2, maximum: 10000, default: 100}
      responses:
        '200':
          description: Both twins and the change of each index.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/WhatIf'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '422': {$ref: '#/components/responses/Unprocessable'}
        '429': {$ref: '#/components/responses/TooManyRequests'}
  /v1/fits/{id}/simulate.svg:
    parameters:
      - $ref: '#/components/parameters/Id'
    get:
      summary: The what-if drawn, fitted and modified pressure and flow (SVG).
      description: 'Each query parameter names a model parameter and its change, as in the JSON route: `?r_sys=-10%25&c_ao=1.5`.'
      parameters:
        - {name: c_ao, in: query, schema: {$ref: '#/components/schemas/ParamChangeText'}}
        - {name: c_sv, in: query, schema: {$ref: '#/components/schemas/ParamChangeText'}}
        - {name: e_max, in: query, schema: {$ref: '#/components/schemas/ParamChangeText'}}
        - {name: e_min, in: query, schema: {$ref: '#/components/schemas/ParamChangeText'}}
        - {name: r_mv, in: query, schema: {$ref: '#/components/schemas/ParamChangeText'}}
        - {name: r_sys, in: query, schema: {$ref: '#/components/schemas/ParamChangeText'}}
        - {name: period, in: query, schema: {$ref: '#/components/schemas/ParamChangeText'}}
        - {name: t_peak, in: query, schema: {$ref: '#/components/schemas/ParamChangeText'}}
        - {name: v_tot, in: query, schema: {$ref: '#/components/schemas/ParamChangeText'}}
        - {name: z_ao, in: query, schema: {$ref: '#/components/schemas/ParamChangeText'}}
      responses:
        '200':
          description: The picture.
          content:
            image/svg+xml: {}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
        '422': {$ref: '#/components/responses/Unprocessable'}
  /v1/cohorts/{tag}/variability:
    get:
      summary: Variability of the estimates across a cohort (paper 2).
      description: |
        Over the fits of one model (default closed) and pressure kind (needed when the
        cohort has more than one: 422 otherwise) of the participants whose `cohort` is
        `tag`, per estimated parameter, each as quartiles with IQR/median:
        `single_visit` over the fits of each fit's kept multi-start spread (how well the
        optimiser agrees with itself); `multiple_visit` over the participants with two or
        more visits of each one's spread across visits (`per_participant` lists them);
        `population` over the participants of each one's median estimate.
      parameters:
        - {name: tag, in: path, required: true, schema: {type: string, minLength: 1, maxLength: 100}}
        - $ref: '#/components/parameters/Model'
        - $ref: '#/components/parameters/PressureKind'
        - $ref: '#/components/parameters/Finger'
        - $ref: '#/components/parameters/Estimates'
      responses:
        '200':
          description: The variability per parameter.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/CohortVariability'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
        '422': {$ref: '#/components/responses/Unprocessable'}
  /v1/cohorts/{tag}/changes:
    get:
      summary: Model against conventional changes between visits across a cohort (paper 3).
      description: |
        For C_ao, R_sys and E_max (where ESV was measured): the relative changes (%)
        between consecutive visits of each participant of the model estimate and of
        the conventional estimate (C = SV/PP, R = MAP/CO, E_max = SBP/ESV), their
        Pearson r with its two-sided p-value and Fisher-z 95 % interval, pooled and per
        visit pair (from visit k to k + 1, where four or more participants have it).
      parameters:
        - {name: tag, in: path, required: true, schema: {type: string, minLength: 1, maxLength: 100}}
        - $ref: '#/components/parameters/Model'
        - $ref: '#/components/parameters/PressureKind'
        - $ref: '#/components/parameters/Finger'
        - $ref: '#/components/parameters/Estimates'
      responses:
        '200':
          description: The change correlations per parameter.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/CohortChanges'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
        '422': {$ref: '#/components/responses/Unprocessable'}
  /v1/cohorts/{tag}/regression:
    get:
      summary: Regression to the mean and covariate models over a cohort (paper 3).
      description: |
        `method=ols` (default): ordinary least squares, with an intercept, of the
        z-scored relative change (%) of `parameter` from each participant's first to
        last visit on `covariates` (default `baseline`: regression to the mean).
        `method=mixed`: a linear mixed model of the z-scored estimate at every visit on
        the visit number and `covariates` (bmi, sv, vo2max at the visit; age, sex),
        with a random intercept per participant, by REML (normal p-values). Coefficients
        with standard errors and p-values; for OLS also R², adjusted R², F and its p;
        for the mixed model the group and residual variances. Participants without what
        a covariate needs are left out with the reason. A constant or collinear
        covariate is a 422 naming `covariates`.
      parameters:
        - {name: tag, in: path, required: true, schema: {type: string, minLength: 1, maxLength: 100}}
        - $ref: '#/components/parameters/Model'
        - $ref: '#/components/parameters/PressureKind'
        - $ref: '#/components/parameters/Finger'
        - $ref: '#/components/parameters/Estimates'
        - {name: parameter, in: query, required: true, schema: {$ref: '#/components/schemas/ParamNameEnum'}}
        - name: covariates
          in: query
          description: Comma-separated.
          schema: {type: string, pattern: '^((baseline|age|sex|bmi|sv|vo2max|bmi_change|sv_change|vo2max_change)(,(baseline|age|sex|bmi|sv|vo2max|bmi_change|sv_change|vo2max_change))*)?$'}
        - {name: method, in: query, schema: {type: string, enum: [ols, mixed], default: ols}}
      responses:
        '200':
          description: The regression.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/CohortRegression'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
        '422': {$ref: '#/components/responses/Unprocessable'}
  /v1/cohorts/{tag}/paired:
    get:
      summary: Paired t-test of one parameter between two kinds of estimate over a cohort.
      description: |
        `compare=models`: closed against open loop on the same visits (of one
        `pressure_kind` if given); `compare=pressure_kinds`: finger against carotid
        waveforms of the same participant and day (`measured_on`, else `day_label`), for
        one model (default closed), the finger estimates those of the waveform as
        recorded (`finger=recorded`, the default) or of the central waveform a transfer
        made of it (`finger=central`, uploads with `transfer`); `compare=windkessel`: the
        isolated Windkessel's estimate against the model's on the same visits (of one
        model, default closed, and one `pressure_kind` if given, finger fits as `finger`
        says; `parameter` r_sys, c_ao
        or z_ao, else a 422 naming `parameter`), the comparison the thesis proposes;
        with `estimates=trusted` (default) only pairs whose two estimates are trusted
        (the Windkessel's: not `not_determined`). Mean difference (b − a) with its 95 % interval, t,
        degrees of freedom and the two-sided p-value. Fewer than two pairs, or pairs that
        do not differ at all, are a 422 naming `compare`.
      parameters:
        - {name: tag, in: path, required: true, schema: {type: string, minLength: 1, maxLength: 100}}
        - {name: parameter, in: query, required: true, schema: {$ref: '#/components/schemas/ParamNameEnum'}}
        - {name: compare, in: query, required: true, schema: {type: string, enum: [models, pressure_kinds, windkessel]}}
        - $ref: '#/components/parameters/Model'
        - $ref: '#/components/parameters/PressureKind'
        - {name: finger, in: query, description: 'The finger estimates of compare=pressure_kinds and compare=windkessel (ignored by compare=models).', schema: {type: string, enum: [recorded, central]}}
        - $ref: '#/components/parameters/Estimates'
      responses:
        '200':
          description: The paired test.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/PairedTest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
        '422': {$ref: '#/components/responses/Unprocessable'}
  /v1/analyses/sensitivity:
    post:
      summary: Queue a Sobol sensitivity study of a model or of a fit's twin.
      parameters:
        - $ref: '#/components/parameters/IdempotencyKey'
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: '#/components/schemas/SensitivityRequest'}
      responses:
        '202':
          description: The analysis, queued (Location points to it).
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Analysis'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {description: 'A retry (same Idempotency-Key and body) of a request whose analysis was deleted since.', content: {application/problem+json: {schema: {$ref: '#/components/schemas/Problem'}}}}
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '422': {$ref: '#/components/responses/Unprocessable'}
        '429': {$ref: '#/components/responses/TooManyRequests'}
        '503': {$ref: '#/components/responses/QueueFull'}
  /v1/analyses/ssrm:
    post:
      summary: Queue one of paper 1's stepwise subset reduction studies.
      parameters:
        - $ref: '#/components/parameters/IdempotencyKey'
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: '#/components/schemas/SsrmRequest'}
      responses:
        '202':
          description: The analysis, queued (Location points to it).
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Analysis'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {description: 'A retry (same Idempotency-Key and body) of a request whose analysis was deleted since.', content: {application/problem+json: {schema: {$ref: '#/components/schemas/Problem'}}}}
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '422': {$ref: '#/components/responses/Unprocessable'}
        '429': {$ref: '#/components/responses/TooManyRequests'}
        '503': {$ref: '#/components/responses/QueueFull'}
  /v1/analyses/{id}:
    parameters:
      - $ref: '#/components/parameters/Id'
    get:
      summary: An analysis, with its report once it succeeded.
      parameters:
        - $ref: '#/components/parameters/IfNoneMatch'
      responses:
        '200':
          description: The analysis (with ETag).
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Analysis'}
        '304': {$ref: '#/components/responses/NotModified'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
    delete:
      summary: Delete an analysis and its report (one still queued or running is cancelled first).
      responses:
        '204': {description: Deleted.}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
        '429': {$ref: '#/components/responses/TooManyRequests'}
  /v1/analyses/{id}/plot.svg:
    parameters:
      - $ref: '#/components/parameters/Id'
    get:
      summary: An SSRM's mean absolute percentage errors as grouped bars, one group per subset (SVG).
      responses:
        '200':
          description: The picture.
          content:
            image/svg+xml: {}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
  /v1/participants/{id}/trend.svg:
    parameters:
      - $ref: '#/components/parameters/Id'
    get:
      summary: Each estimated parameter over the visits with its 95 % interval, unconverged fits marked, a parameter the data do not determine drawn hollow without bars (its value is an assumption), and the conventional estimate (SVG).
      parameters:
        - $ref: '#/components/parameters/Model'
        - $ref: '#/components/parameters/PressureKind'
        - $ref: '#/components/parameters/Finger'
      responses:
        '200':
          description: The picture (closed loop and the first pressure kind unless asked otherwise).
          content:
            image/svg+xml: {}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
        '422': {$ref: '#/components/responses/Unprocessable'}
  /v1/simulate:
    post:
      summary: Simulate one periodic cycle synchronously (2–10000 points).
      description: |
        Parameters outside the box of SimulationParams get 422 naming the field, as do
        E_min ≥ E_max and t_peak ≥ period. A set inside it without a periodic steady
        state or without ejection (a weak ventricle against a high resistance, a period
        too short to relax: about 2 % of uniform draws) gets 422 with the physical reason.
      requestBody:
        required: true
        content:
          application/json:
            schema:
              type: object
              additionalProperties: false
              required: [model, params]
              properties:
                model: {type: string, enum: [open, closed]}
                params: {$ref: '#/components/schemas/SimulationParams'}
                points: {type: integer, minimum: 2, maximum: 10000, default: 100}
                from_valve_opening: {type: boolean, default: false}
              oneOf:
                - properties: {model: {const: open}}
                - properties: {model: {const: closed}, params: {required: [c_sv, v_tot]}}
      responses:
        '200':
          description: The simulated cycle.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Simulation'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '422': {$ref: '#/components/responses/Unprocessable'}
        '429': {$ref: '#/components/responses/TooManyRequests'}
  /v1/webhooks:
    get:
      summary: The webhooks this key reaches (write keys).
      description: A key scoped to cohorts sees only webhooks filtered to one of its cohorts.
      responses:
        '200':
          description: The webhooks, oldest first.
          content:
            application/json:
              schema:
                type: object
                additionalProperties: false
                required: [items]
                properties:
                  items: {type: array, items: {$ref: '#/components/schemas/Webhook'}}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
    post:
      summary: Make a webhook (write keys); its signing secret is in this response only.
      description: |
        Each job that ends with one of `events` is posted to `url`, signed (Standard
        Webhooks 1.0), at least once: the delivery is stored with the job's end and
        retried with exponential backoff and jitter for 24 h. The URL must be http or
        https, without user, password or fragment, and its host must resolve to public
        addresses only, unless the operator started the service with
        `--webhook-allow-private` (422 naming `url` otherwise). A key scoped to cohorts
        must give one of its cohorts as `cohort`.
      requestBody:
        required: true
        content:
          application/json:
            schema:
              type: object
              additionalProperties: false
              required: [url, events]
              properties:
                url: {type: string, minLength: 1, maxLength: 2000, pattern: '^[Hh][Tt][Tt][Pp][Ss]?://'}
                events: {type: array, minItems: 1, items: {$ref: '#/components/schemas/WebhookEventName'}}
                cohort: {type: [string, 'null'], minLength: 1, maxLength: 100}
                description: {type: [string, 'null'], maxLength: 200}
      responses:
        '201':
          description: The webhook with its `secret`.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/NewWebhook'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '422': {$ref: '#/components/responses/Unprocessable'}
        '429': {$ref: '#/components/responses/TooManyRequests'}
  /v1/webhooks/{id}:
    parameters:
      - $ref: '#/components/parameters/Id'
    get:
      summary: One webhook (write keys).
      responses:
        '200':
          description: The webhook.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Webhook'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
    delete:
      summary: Delete a webhook with its deliveries (write keys); no event is sent to it afterwards.
      responses:
        '204': {description: Deleted.}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
        '429': {$ref: '#/components/responses/TooManyRequests'}
  /v1/webhooks/{id}/deliveries:
    parameters:
      - $ref: '#/components/parameters/Id'
    get:
      summary: A webhook's deliveries with every attempt and answer (write keys).
      parameters:
        - $ref: '#/components/parameters/After'
        - $ref: '#/components/parameters/Limit'
        - name: state
          in: query
          schema: {type: string, enum: [pending, delivered, failed]}
      responses:
        '200':
          description: The deliveries, oldest first.
          content:
            application/json:
              schema:
                type: object
                additionalProperties: false
                required: [items]
                properties:
                  items: {type: array, items: {$ref: '#/components/schemas/WebhookDelivery'}}
                  next_after: {type: integer, description: '`after` for the next page; absent on the last page.'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
        '422': {$ref: '#/components/responses/Unprocessable'}
  /v1/webhooks/{id}/deliveries/{delivery_id}/retry:
    parameters:
      - $ref: '#/components/parameters/Id'
      - name: delivery_id
        in: path
        required: true
        description: A delivery of this webhook.
        schema: {type: integer, minimum: 1, maximum: 9223372036854775807}
    post:
      summary: Deliver again now, with the same event id and a new 24 h retry window (write keys).
      description: A delivered or failed delivery becomes pending again; a pending one is due at once. 409 while an attempt is in flight.
      responses:
        '202':
          description: The delivery, due now.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/WebhookDelivery'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
        '409': {$ref: '#/components/responses/Conflict'}
        '429': {$ref: '#/components/responses/TooManyRequests'}
  /v1/keys:
    get:
      summary: Every API key (admin only).
      responses:
        '200':
          description: The keys, oldest first.
          content:
            application/json:
              schema:
                type: object
                additionalProperties: false
                properties:
                  items: {type: array, items: {$ref: '#/components/schemas/Key'}}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
    post:
      summary: Create a key (admin only); its token is in this response only.
      requestBody:
        required: true
        content:
          application/json:
            schema:
              type: object
              additionalProperties: false
              required: [role]
              properties:
                role: {type: string, enum: [read, write, admin]}
                label: {type: [string, 'null'], maxLength: 200}
                cohorts:
                  oneOf:
                    - type: array
                      minItems: 1
                      maxItems: 100
                      items: {type: string, minLength: 1, maxLength: 100}
                    - {type: 'null'}
                  description: |
                    Scope the key to these cohorts (duplicates merged): it then sees,
                    lists and changes only participants whose cohort is one of them, and
                    what belongs to them (measurements, jobs, fits, analyses of a fit,
                    history, changes, pictures) and the statistics of those cohorts;
                    anything else answers 404, as if it did not exist. It creates
                    participants only in them and cannot move one outside them (422).
                    Studies around nominal parameters and simulations belong to no
                    participant and are reachable by every key. Absent or null: every
                    participant. An admin key cannot be scoped.
              not:
                required: [role, cohorts]
                properties:
                  role: {const: admin}
                  cohorts: {type: array}
      responses:
        '201':
          description: The key with its `token` (only the token's SHA-256 hash is stored).
          content:
            application/json:
              schema: {$ref: '#/components/schemas/NewKey'}
        '400': {$ref: '#/components/responses/BadRequest'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '413': {$ref: '#/components/responses/PayloadTooLarge'}
        '422': {$ref: '#/components/responses/Unprocessable'}
        '429': {$ref: '#/components/responses/TooManyRequests'}
  /v1/keys/{id}:
    parameters:
      - $ref: '#/components/parameters/Id'
    delete:
      summary: Revoke a key at once (admin only).
      description: Revoking a revoked key changes nothing. The last admin key that is not revoked cannot be revoked (409).
      responses:
        '200':
          description: The key as it now is.
          content:
            application/json:
              schema: {$ref: '#/components/schemas/Key'}
        '401': {$ref: '#/components/responses/Unauthorized'}
        '403': {$ref: '#/components/responses/Forbidden'}
        '404': {$ref: '#/components/responses/NotFound'}
        '409': {$ref: '#/components/responses/Conflict'}
        '429': {$ref: '#/components/responses/TooManyRequests'}
