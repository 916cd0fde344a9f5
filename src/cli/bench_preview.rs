//! `fauna bench preview`: the live preview (issue 21) as an annotator meets
//! it. An in-process server with the template of `--set` uploaded; a prior
//! learned on it by a `proposed` job of `--learn` views and stored; `--fits`
//! training fits kept running; then each of `--held-out` other views
//! clicked in as a user would: 6 clicks, one more per preview up to
//! `--clicks`, then every fifth click moved by 3 px, then, as when the user
//! pauses, the last clicks sent back with the answer's token up to
//! `--refinements` times until the fit converges. It prints the latency
//! from request to response (p50/p99/max) of the previews and of the
//! refinements, and the previews refused (422: clicks that do not make a
//! camera), then, in this process, how far each view's last preview, and
//! each refinement of it, lies from the full `prior` fit of the same clicks
//! on the same coarse tets (Table 1's mean distance: similarity-aligned, in
//! units of the diagonal).

use super::bench_serve::{
    check, percentile, post_annotations, start_server, submit, upload_template, wait_for,
};
use super::experiment::load_set;
use anyhow::{bail, Context, Result};
use base64::Engine;
use clap::Args;
use fauna::annotations::{AnnotatedImage, Annotations, VERSION};
use fauna::eval::evaluate;
use fauna::experiment::{make_views, PoseSet, Protocol};
use fauna::fit::output::StiffnessFile;
use fauna::fit::{fit, solver_for, FitJob, FitParams, Mode};
use fauna::mesh::{SurfaceMesh, Vec3};
use fauna::prepare::{prepare, Mesher, PrepareParams};
use fauna::preview;
use serde_json::{json, Value};
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

#[derive(Debug, Args)]
pub struct PreviewBench {
    /// `synth` (the synthetic animal) or a pose set directory
    /// (`template.obj` + `gt/*.obj`, e.g. a Sumner set).
    #[arg(long, default_value = "synth")]
    set: String,
    /// For `synth`: polygonise the animal this many times finer (2: about
    /// 31,000 vertices).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=4))]
    detail: u32,
    /// Training fits running on the server meanwhile.
    #[arg(long, default_value_t = 2)]
    fits: usize,
    /// Clicks per view.
    #[arg(long, default_value_t = 35)]
    clicks: usize,
    /// Views (one per pose) the prior is learned on.
    #[arg(long, default_value_t = 4)]
    learn: usize,
    /// Views of other poses that are previewed.
    #[arg(long, default_value_t = 3)]
    held_out: usize,
    /// Refinements of each view's last preview at most (the annotator's 8).
    #[arg(long, default_value_t = 8)]
    refinements: usize,
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

pub fn run(args: &PreviewBench) -> Result<()> {
    let set = if args.set == "synth" {
        PoseSet::synthetic_in_detail(args.learn + args.held_out, args.seed, args.detail)?
    } else {
        load_set(&PathBuf::from(&args.set))?
    };
    if set.poses.len() < args.learn + args.held_out {
        bail!(
            "the set has {} poses, fewer than --learn {} + --held-out {}",
            set.poses.len(),
            args.learn,
            args.held_out
        );
    }
    let views = make_views(
        &set,
        &Protocol {
            views: 1,
            clicks: args.clicks,
            seed: args.seed,
            ..Protocol::default()
        },
    )?;
    let images = &views.annotations.images;
    let (learn, held_out) = (
        &images[..args.learn],
        &images[args.learn..args.learn + args.held_out],
    );
    println!(
        "template: {} vertices; prior learned on {} views, {} views previewed with {} clicks",
        set.template.positions.len(),
        learn.len(),
        held_out.len(),
        args.clicks
    );
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let (prior, sequences) = runtime.block_on(serve(args, &set, learn, held_out))?;
    fidelity(&set, &prior, &sequences)
}

/// One held-out view's previews: (clicks sent, client seconds, server
/// seconds) of each answered one, the refusals, and the last image sent with
/// its answer (null when refused).
struct Sequence {
    /// (clicks, seconds at the client, seconds on the server) per preview.
    timings: Vec<(usize, f64, f64)>,
    refused: Vec<String>,
    last: (AnnotatedImage, Value),
    /// The refinements of the last preview: their answers and seconds at
    /// the client.
    refined: Vec<(Value, f64)>,
}

async fn serve(
    args: &PreviewBench,
    set: &PoseSet,
    learn: &[AnnotatedImage],
    held_out: &[AnnotatedImage],
) -> Result<(StiffnessFile, Vec<Sequence>)> {
    let (_dir, server, client) = start_server(args.fits).await?;
    let fail = anyhow::Error::msg;
    let started = Instant::now();
    let template = upload_template(&client, &set.template, None).await?;
    println!(
        "template prepared (its tets and the preview's) in {:.1} s",
        started.elapsed().as_secs_f64()
    );
    let annotations = Annotations {
        version: VERSION,
        images: learn.to_vec(),
    };
    let set_id = post_annotations(&client, template, &annotations).await?;
    let started = Instant::now();
    let job = submit(
        &client,
        &json!({
            "template_id": template, "annotation_set_id": set_id, "mode": "proposed"
        }),
    )
    .await?;
    wait_for(&client, job, "succeeded", Duration::from_secs(3600)).await?;
    let p = client
        .post_json(
            "/v1/priors",
            &json!({ "job_id": job, "species": "bench", "name": "bench" }),
        )
        .await
        .map_err(fail)?;
    check(&p, 201, "storing the prior")?;
    let prior_id = p.json()["id"].as_i64().context("prior id")?;
    let file = client
        .get(&format!("/v1/priors/{prior_id}/stiffness.json"))
        .await
        .map_err(fail)?;
    check(&file, 200, "reading the prior")?;
    let prior: StiffnessFile = serde_json::from_slice(&file.body)?;
    println!("prior learned in {:.1} s", started.elapsed().as_secs_f64());
    // training fits that run until cancelled
    let long = json!({
        "template_id": template, "annotation_set_id": set_id, "mode": "proposed",
        "params": { "max_iter": 100000, "tolerance": 0.0 }
    });
    let mut running = Vec::new();
    for _ in 0..args.fits {
        running.push(submit(&client, &long).await?);
    }
    for &id in &running {
        wait_for(&client, id, "running", Duration::from_secs(120)).await?;
    }
    println!("{} training fits running", running.len());
    let path = format!("/v1/templates/{template}/preview");
    let mut sequences = Vec::new();
    for image in held_out {
        let mut sequence = Sequence {
            timings: Vec::new(),
            refused: Vec::new(),
            last: (image.clone(), Value::Null),
            refined: Vec::new(),
        };
        let mut sent = image.clone();
        let steps = (6..=image.clicks.len()).map(|n| (n, None)).chain(
            (0..image.clicks.len())
                .step_by(5)
                .map(|k| (image.clicks.len(), Some(k))),
        );
        for (n, moved) in steps {
            sent.clicks = image.clicks[..n].to_vec();
            if let Some(k) = moved {
                sent.clicks[k].x += 3.0;
            }
            let body = json!({ "image": sent, "prior_id": prior_id });
            let t = Instant::now();
            let r = client.post_json(&path, &body).await.map_err(fail)?;
            let seconds = t.elapsed().as_secs_f64();
            let answer = r.json();
            if r.status == 422 {
                sequence
                    .refused
                    .push(format!("{} clicks: {}", n, answer["error"]["message"]));
                sequence.last = (sent.clone(), Value::Null);
                continue;
            }
            check(&r, 200, &format!("previewing {} with {n} clicks", image.id))?;
            sequence
                .timings
                .push((n, seconds, answer["seconds"].as_f64().unwrap_or(f64::NAN)));
            sequence.last = (sent.clone(), answer);
        }
        let mut answer = sequence.last.1.clone();
        while !answer.is_null()
            && answer["converged"] == false
            && sequence.refined.len() < args.refinements
        {
            let body = json!({ "image": sent, "prior_id": prior_id, "token": answer["token"] });
            let t = Instant::now();
            let r = client.post_json(&path, &body).await.map_err(fail)?;
            check(&r, 200, &format!("refining the preview of {}", image.id))?;
            answer = r.json();
            sequence
                .refined
                .push((answer.clone(), t.elapsed().as_secs_f64()));
        }
        sequences.push(sequence);
    }
    for id in running {
        let _ = client
            .post_json(&format!("/v1/jobs/{id}/cancel"), &json!({}))
            .await;
    }
    server.shutdown().await?;
    report_latency(&sequences, args.fits);
    Ok((prior, sequences))
}

fn report_latency(sequences: &[Sequence], fits: usize) {
    let mut client: Vec<Duration> = Vec::new();
    let mut server: Vec<Duration> = Vec::new();
    for &(_, c, sv) in sequences.iter().flat_map(|s| &s.timings) {
        client.push(Duration::from_secs_f64(c));
        server.push(Duration::from_secs_f64(sv));
    }
    client.sort();
    server.sort();
    println!(
        "previews: {} answered with {fits} training fits running: request to response {} (on the server: p50 {:.0} ms)",
        client.len(),
        spread(&client),
        percentile(&server, 0.5).as_secs_f64() * 1e3,
    );
    let mut slowest: Vec<(usize, f64, f64)> = sequences
        .iter()
        .flat_map(|s| s.timings.iter().copied())
        .collect();
    slowest.sort_by(|a, b| b.1.total_cmp(&a.1));
    for (n, c, _) in slowest.iter().take(3) {
        println!("  slow: {:.0} ms ({n} clicks)", c * 1e3);
    }
    let mut refinements: Vec<Duration> = sequences
        .iter()
        .flat_map(|s| &s.refined)
        .map(|&(_, seconds)| Duration::from_secs_f64(seconds))
        .collect();
    refinements.sort();
    println!(
        "refinements: {} answered: request to response {}",
        refinements.len(),
        spread(&refinements),
    );
    let refused: Vec<&String> = sequences.iter().flat_map(|s| &s.refused).collect();
    println!("refused (422): {}", refused.len());
    for r in refused {
        println!("  {r}");
    }
}

/// "p50 …, p99 …, max … ms" of the sorted latencies `sorted`.
fn spread(sorted: &[Duration]) -> String {
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    format!(
        "p50 {:.0} ms, p99 {:.0} ms, max {:.0} ms",
        ms(percentile(sorted, 0.5)),
        ms(percentile(sorted, 0.99)),
        ms(sorted.last().copied().unwrap_or_default()),
    )
}

/// Each view's last preview against the full `prior` fit of its clicks on
/// the coarse tets.
fn fidelity(set: &PoseSet, prior: &StiffnessFile, sequences: &[Sequence]) -> Result<()> {
    let coarse = prepare(
        &set.template,
        None,
        &preview::prepare_params(PrepareParams::default().seed),
        Mesher::InProcess,
        Vec::new(),
    )?;
    let bounds = preview::prior_bounds(prior, &coarse.tets)?;
    let (mut distances, mut refined_distances) = (Vec::new(), Vec::new());
    for Sequence {
        last: (sent, answer),
        refined,
        ..
    } in sequences
    {
        let annotations = Annotations {
            version: VERSION,
            images: vec![sent.clone()],
        };
        let params = FitParams::default();
        let job = FitJob {
            template: &coarse,
            annotations: &annotations,
            mode: Mode::Prior,
            prior: Some(&bounds),
            params: &params,
        };
        let started = Instant::now();
        let full = match fit(
            &job,
            solver_for(Mode::Prior, None)?.as_mut(),
            &mut |_| {},
            &AtomicBool::new(false),
        ) {
            Ok(full) => full,
            Err(e) => {
                println!("{}: the full prior fit fails ({e})", sent.id);
                continue;
            }
        };
        let seconds = started.elapsed().as_secs_f64();
        if answer.is_null() {
            println!("{}: its last preview was refused", sent.id);
            continue;
        }
        // as Table 1 scores a surface: similarity-aligned, in units of the
        // reference's diagonal (the shape's global turn trades against the
        // camera's, so the frames of two fits differ by a rotation)
        let reference =
            SurfaceMesh::new(full.images[0].surface.clone(), set.template.faces.clone());
        let distance = |answer: &Value| -> Result<f64> {
            Ok(evaluate(&positions(answer)?, &reference)?.mean_distance)
        };
        let mean = distance(answer)?;

        println!(
            "{}: the last preview is {:.3}% of the diagonal from the full prior fit on {} tets ({:.1} s; preview RMSE {:.2} px, full {:.2} px)",
            sent.id,
            100.0 * mean,
            coarse.tets.tets.len(),
            seconds,
            answer["reprojection_rmse_px"].as_f64().unwrap_or(f64::NAN),
            full.images[0].reprojection_rmse_px,
        );
        distances.push(mean);
        let mut last = mean;
        let mut steps = Vec::new();
        for (k, (answer, _)) in refined.iter().enumerate() {
            last = distance(answer)?;
            steps.push(format!(
                "{}: {:.3}% ({:.2} px{})",
                k + 1,
                100.0 * last,
                answer["reprojection_rmse_px"].as_f64().unwrap_or(f64::NAN),
                if answer["converged"] == true {
                    ", converged"
                } else {
                    ""
                }
            ));
        }
        println!("  refined {}", steps.join(", "));
        refined_distances.push(last);
    }
    let summary = |what: &str, distances: &[f64]| {
        let worst = distances.iter().copied().fold(0.0, f64::max);
        let mean = distances.iter().sum::<f64>() / distances.len().max(1) as f64;
        println!(
            "{what} against the full prior fit: mean {:.3}%, worst {:.3}% of the diagonal",
            100.0 * mean,
            100.0 * worst
        );
    };
    summary("preview", &distances);
    summary("refined preview", &refined_distances);
    Ok(())
}

/// The deformed surface of a preview's answer.
fn positions(answer: &Value) -> Result<Vec<Vec3>> {
    let bytes = base64::engine::general_purpose::STANDARD.decode(
        answer["surface"]["positions"]
            .as_str()
            .context("no surface")?,
    )?;
    Ok(bytes
        .chunks_exact(12)
        .map(|c| {
            let f = |i: usize| f32::from_le_bytes(c[i..i + 4].try_into().unwrap()) as f64;
            Vec3::new(f(0), f(4), f(8))
        })
        .collect())
}
