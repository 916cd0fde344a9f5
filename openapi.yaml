openapi: 3.1.0
info:
  title: fauna fitting service
  version: 1.0.0
  description: |
    Templates, annotation sets, fitting jobs, their progress and results, and
    species priors (Kanazawa et al. 2016, docs/design.md §4). Every resource is
    under /v1. With a token file, /v1 routes need `Authorization: Bearer
    TOKEN`: a read token may GET and preview, everything else needs a
    write token.
    Errors are `{"error": {"code", "message", "details"}}`.
  license:
    name: MIT OR Apache-2.0
servers:
  - url: http://127.0.0.1:8080
security:
  - bearer: []
tags:
  - name: templates
  - name: annotations
  - name: jobs
  - name: priors
  - name: operations
  - name: ui

paths:
  /healthz:
    get:
      tags: [operations]
      summary: Liveness.
      security: []
      responses:
        "200":
          description: The process answers.
          content:
            application/json:
              schema: { $ref: "#/components/schemas/Status" }
  /readyz:
    get:
      tags: [operations]
      summary: Readiness (database and file store reachable, migrations applied, disks not full).
      security: []
      responses:
        "200":
          description: Ready.
          content:
            application/json:
              schema: { $ref: "#/components/schemas/Status" }
        "503": { $ref: "#/components/responses/Error" }
  /metrics:
    get:
      tags: [operations]
      summary: Prometheus metrics (jobs by state, fit seconds, HTTP requests by route and status).
      security: []
      responses:
        "200":
          description: Prometheus text exposition format.
          content:
            text/plain:
              schema: { type: string }
  /openapi.yaml:
    get:
      tags: [operations]
      summary: This document.
      security: []
      responses:
        "200":
          description: The OpenAPI document.
          content:
            application/yaml:
              schema: { type: object, required: [openapi, info, paths, components] }
  /:
    get:
      tags: [ui]
      summary: The web annotator and viewer (index.html).
      security: []
      responses:
        "200":
          description: The page.
          content:
            text/html: { schema: { type: string } }
  /ui/{file}:
    get:
      tags: [ui]
      summary: A static file of the web annotator (ES modules and CSS, compiled into the binary).
      security: []
      parameters:
        - { name: file, in: path, required: true, schema: { type: string } }
      responses:
        "200":
          description: The file.
          content:
            text/javascript: { schema: { type: string } }
            text/css: { schema: { type: string } }
        "404": { $ref: "#/components/responses/Error" }

  /v1/templates:
    get:
      tags: [templates]
      summary: List templates.
      parameters:
        - { name: species, in: query, schema: { type: string } }
        - $ref: "#/components/parameters/limit"
        - $ref: "#/components/parameters/after"
      responses:
        "200":
          description: A page of templates.
          content:
            application/json:
              schema: { $ref: "#/components/schemas/TemplatePage" }
        "400": { $ref: "#/components/responses/Error" }
        "401": { $ref: "#/components/responses/Error" }
    post:
      tags: [templates]
      summary: Upload a template mesh; it is tetrahedralised and embedded before the answer.
      description: |
        The mesh is the raw body (Content-Type model/obj, model/gltf-binary,
        model/gltf+json, model/ply, model/off, or application/octet-stream
        with `format`; sniffed when neither says) or the `mesh` file part of
        a multipart/form-data body whose other parts are the query's fields.
        `format` wins over the Content-Type. Without either, the format is
        told from the first bytes (GLB, glTF, PLY, OFF or OBJ), or the upload
        is 422 `invalid_format`. Bytes that are not a mesh of their format
        (docs/design.md §2), or one with non-manifold edges, are 422
        `invalid_mesh`: a schema cannot say which bytes are a mesh.
      parameters:
        - { name: name, in: query, schema: { $ref: "#/components/schemas/Label" } }
        - { name: species, in: query, schema: { type: string } }
        - { name: target_tets, in: query, schema: { $ref: "#/components/schemas/TargetTets" } }
        - { name: seed, in: query, schema: { $ref: "#/components/schemas/Seed" } }
        - { name: format, in: query, schema: { $ref: "#/components/schemas/MeshFormat" } }
      requestBody:
        required: true
        content:
          model/obj: { schema: { type: string, format: binary } }
          model/gltf-binary: { schema: { type: string, format: binary } }
          model/gltf+json: { schema: { type: string, format: binary } }
          model/ply: { schema: { type: string, format: binary } }
          model/off: { schema: { type: string, format: binary } }
          application/octet-stream: { schema: { type: string, format: binary } }
          multipart/form-data:
            schema:
              type: object
              required: [mesh]
              additionalProperties: false
              properties:
                mesh: { type: string, format: binary, description: "Its format: `format`, else the part's Content-Type, else its file name's extension, else sniffed." }
                name: { $ref: "#/components/schemas/Label" }
                species: { type: string }
                target_tets: { $ref: "#/components/schemas/TargetTets" }
                seed: { $ref: "#/components/schemas/Seed" }
                format: { $ref: "#/components/schemas/MeshFormat" }
      responses:
        "201":
          description: The prepared template.
          headers:
            Location: { $ref: "#/components/headers/Location" }
          content:
            application/json:
              schema: { $ref: "#/components/schemas/Template" }
        "400": { $ref: "#/components/responses/Error" }
        "401": { $ref: "#/components/responses/Error" }
        "403": { $ref: "#/components/responses/Error" }
        "413": { $ref: "#/components/responses/Error" }
        "415": { $ref: "#/components/responses/Error" }
        "422": { $ref: "#/components/responses/Error" }
        "503": { $ref: "#/components/responses/Error" }
        "507": { $ref: "#/components/responses/Error" }
  /v1/templates/{id}:
    parameters:
      - $ref: "#/components/parameters/id"
    get:
      tags: [templates]
      summary: One template.
      responses:
        "400": { $ref: "#/components/responses/Error" }
        "200":
          description: The template.
          content:
            application/json:
              schema: { $ref: "#/components/schemas/Template" }
        "401": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }
    delete:
      tags: [templates]
      summary: Delete a template with its annotation sets and finished jobs.
      description: Refused (409) while queued or running jobs use it or priors were learned on it.
      responses:
        "400": { $ref: "#/components/responses/Error" }
        "204": { description: Deleted. }
        "401": { $ref: "#/components/responses/Error" }
        "403": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }
        "409": { $ref: "#/components/responses/Error" }
        "507": { $ref: "#/components/responses/Error" }
  /v1/templates/{id}/mesh.glb:
    parameters:
      - $ref: "#/components/parameters/id"
    get:
      tags: [templates]
      summary: The template surface as GLB.
      responses:
        "400": { $ref: "#/components/responses/Error" }
        "200":
          description: GLB.
          content:
            model/gltf-binary: { schema: { type: string, format: binary } }
        "401": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }
  /v1/templates/{id}/tetmesh:
    parameters:
      - $ref: "#/components/parameters/id"
    get:
      tags: [templates]
      summary: The template's tet mesh (tetmesh.json, template units).
      responses:
        "400": { $ref: "#/components/responses/Error" }
        "200":
          description: "{vertices, tets}"
          content:
            application/json:
              schema: { $ref: "#/components/schemas/TetMesh" }
        "401": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }
  /v1/templates/{id}/preview:
    parameters:
      - $ref: "#/components/parameters/id"
    post:
      tags: [templates]
      summary: A live preview of one image's fit, for an annotator while clicking.
      description: |
        Fits one image's clicks with a species prior (the `prior` mode's
        problem, from the rest pose) on a coarse tet mesh kept for previews
        (about 200 tets, prepared with the template) with a short schedule,
        and answers at once: it runs on threads of its own, never behind
        queued jobs, and stops when the client goes away. A read token may
        call it; nothing is stored but the fits kept in memory (below).

        Each answer carries a `token`. The same image (and prior) sent
        again with it refines that fit: a few more outer iterations of its
        last step, from where it stopped, towards where the full `prior`
        fit ends (a client refines while the user's clicks rest, until
        `converged`). Fits are kept in the answering process's memory, a
        few dozen at most; a token it does not hold, or sent with other
        clicks, gets a preview from rest (`refinements` 0), never an error.
      requestBody:
        required: true
        content:
          application/json:
            schema: { $ref: "#/components/schemas/PreviewRequest" }
      responses:
        "200":
          description: The fitted camera, the deformed surface and each click's verdict.
          content:
            application/json:
              schema: { $ref: "#/components/schemas/Preview" }
        "400": { $ref: "#/components/responses/Error" }
        "401": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }
        "413": { $ref: "#/components/responses/Error" }
        "415": { $ref: "#/components/responses/Error" }
        "422":
          description: |
            `invalid_annotations` (the clicks, listed in `details.issues`),
            `invalid_body`, `prior_mismatch` (a prior of another template)
            or `preview_failed` (no camera fits the clicks).
          content:
            application/json:
              schema: { $ref: "#/components/schemas/Error" }
        "503": { $ref: "#/components/responses/Error" }
  /v1/templates/{id}/annotations:
    parameters:
      - $ref: "#/components/parameters/id"
    get:
      tags: [annotations]
      summary: The template's annotation sets.
      parameters:
        - $ref: "#/components/parameters/limit"
        - $ref: "#/components/parameters/after"
      responses:
        "200":
          description: A page of annotation sets.
          content:
            application/json:
              schema: { $ref: "#/components/schemas/AnnotationSetPage" }
        "400": { $ref: "#/components/responses/Error" }
        "401": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }
    post:
      tags: [annotations]
      summary: Store annotated images (annotations.json) after checking them against the template.
      parameters:
        - { name: name, in: query, schema: { type: string } }
      requestBody:
        required: true
        content:
          application/json:
            schema: { $ref: "#/components/schemas/Annotations" }
      responses:
        "201":
          description: The stored set.
          headers:
            Location: { $ref: "#/components/headers/Location" }
          content:
            application/json:
              schema: { $ref: "#/components/schemas/AnnotationSet" }
        "400": { $ref: "#/components/responses/Error" }
        "401": { $ref: "#/components/responses/Error" }
        "403": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }
        "409": { $ref: "#/components/responses/Error" }
        "413": { $ref: "#/components/responses/Error" }
        "415": { $ref: "#/components/responses/Error" }
        "422":
          description: |
            Invalid clicks; `details.issues` lists every problem by image and
            click index (`invalid_annotations`), or the body does not have the
            annotations.json shape (`invalid_body`).
          content:
            application/json:
              schema: { $ref: "#/components/schemas/Error" }
        "507": { $ref: "#/components/responses/Error" }
  /v1/templates/{id}/annotations/{set_id}:
    parameters:
      - $ref: "#/components/parameters/id"
      - { name: set_id, in: path, required: true, schema: { type: integer, format: int64 } }
    get:
      tags: [annotations]
      summary: One annotation set with its annotations.
      responses:
        "400": { $ref: "#/components/responses/Error" }
        "200":
          description: The set.
          content:
            application/json:
              schema: { $ref: "#/components/schemas/AnnotationSetFull" }
        "401": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }
  /v1/templates/{id}/annotations/{set_id}/photos/{image_id}:
    parameters:
      - $ref: "#/components/parameters/id"
      - { name: set_id, in: path, required: true, schema: { type: integer, format: int64 } }
      - { name: image_id, in: path, required: true, description: An image id of the set's annotations., schema: { type: string } }
    post:
      tags: [annotations]
      summary: Store (or replace) the photo of one image of the set.
      requestBody:
        required: true
        content:
          image/png: { schema: { type: string, format: binary } }
          image/jpeg: { schema: { type: string, format: binary } }
          image/webp: { schema: { type: string, format: binary } }
      responses:
        "201":
          description: The stored photo.
          content:
            application/json:
              schema: { $ref: "#/components/schemas/Photo" }
        "400": { $ref: "#/components/responses/Error" }
        "401": { $ref: "#/components/responses/Error" }
        "403": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }
        "409": { $ref: "#/components/responses/Error" }
        "413": { $ref: "#/components/responses/Error" }
        "415": { $ref: "#/components/responses/Error" }
        "422": { $ref: "#/components/responses/Error" }
        "507": { $ref: "#/components/responses/Error" }
    get:
      tags: [annotations]
      summary: The stored photo of one image (its Content-Type as uploaded).
      responses:
        "200":
          description: The photo.
          content:
            image/png: { schema: { type: string, format: binary } }
            image/jpeg: { schema: { type: string, format: binary } }
            image/webp: { schema: { type: string, format: binary } }
        "400": { $ref: "#/components/responses/Error" }
        "401": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }

  /v1/jobs:
    get:
      tags: [jobs]
      summary: List jobs.
      parameters:
        - { name: status, in: query, schema: { $ref: "#/components/schemas/JobStatus" } }
        - { name: template_id, in: query, schema: { type: integer, format: int64 } }
        - $ref: "#/components/parameters/limit"
        - $ref: "#/components/parameters/after"
      responses:
        "200":
          description: A page of jobs.
          content:
            application/json:
              schema: { $ref: "#/components/schemas/JobPage" }
        "400": { $ref: "#/components/responses/Error" }
        "401": { $ref: "#/components/responses/Error" }
    post:
      tags: [jobs]
      summary: Queue a fit.
      requestBody:
        required: true
        content:
          application/json:
            schema: { $ref: "#/components/schemas/JobCreate" }
      responses:
        "202":
          description: The queued job.
          headers:
            Location: { $ref: "#/components/headers/Location" }
          content:
            application/json:
              schema: { $ref: "#/components/schemas/Job" }
        "400": { $ref: "#/components/responses/Error" }
        "401": { $ref: "#/components/responses/Error" }
        "403": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }
        "409": { $ref: "#/components/responses/Error" }
        "413": { $ref: "#/components/responses/Error" }
        "415": { $ref: "#/components/responses/Error" }
        "422": { $ref: "#/components/responses/Error" }
        "507": { $ref: "#/components/responses/Error" }
  /v1/jobs/{id}:
    parameters:
      - $ref: "#/components/parameters/id"
    get:
      tags: [jobs]
      summary: A job's state, attempt, progress summary, timings and error.
      responses:
        "400": { $ref: "#/components/responses/Error" }
        "200":
          description: The job.
          content:
            application/json:
              schema: { $ref: "#/components/schemas/Job" }
        "401": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }
  /v1/jobs/{id}/cancel:
    parameters:
      - $ref: "#/components/parameters/id"
    post:
      tags: [jobs]
      summary: Cancel a job.
      description: A queued job is cancelled at once (200); a running one stops at its next iteration (202).
      responses:
        "400": { $ref: "#/components/responses/Error" }
        "200":
          description: Cancelled.
          content:
            application/json:
              schema: { $ref: "#/components/schemas/Job" }
        "202":
          description: Cancellation requested.
          content:
            application/json:
              schema: { $ref: "#/components/schemas/Job" }
        "401": { $ref: "#/components/responses/Error" }
        "403": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }
        "409": { $ref: "#/components/responses/Error" }
        "507": { $ref: "#/components/responses/Error" }
  /v1/jobs/{id}/progress:
    parameters:
      - $ref: "#/components/parameters/id"
    get:
      tags: [jobs]
      summary: Every progress record (one per schedule step) of the job's current attempt.
      responses:
        "400": { $ref: "#/components/responses/Error" }
        "200":
          description: The records.
          content:
            application/json:
              schema: { $ref: "#/components/schemas/ProgressList" }
        "401": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }
  /v1/jobs/{id}/events:
    parameters:
      - $ref: "#/components/parameters/id"
      - name: Last-Event-ID
        in: header
        description: Resume after this event sequence number.
        schema: { type: integer, format: int64 }
      - name: after
        in: query
        description: Like Last-Event-ID, for clients that cannot set headers.
        schema: { type: integer, format: int64 }
    get:
      tags: [jobs]
      summary: Server-Sent Events of the job.
      description: |
        Every event of the job's log after Last-Event-ID, then new ones as
        they happen: `event: state` (data {status, attempt, error}) on every
        state change and `event: progress` (data: a ProgressRecord with its
        attempt) per schedule step; `id:` is the event's sequence number.
        Keep-alive comments every 15 s; the stream ends after the final state.
        Not compressed.
      responses:
        "200":
          description: The event stream.
          content:
            text/event-stream:
              schema: { $ref: "#/components/schemas/JobEvent" }
        "400": { $ref: "#/components/responses/Error" }
        "401": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }
  /v1/jobs/{id}/results:
    parameters:
      - $ref: "#/components/parameters/id"
    get:
      tags: [jobs]
      summary: The result files of a succeeded job.
      responses:
        "400": { $ref: "#/components/responses/Error" }
        "200":
          description: Index of files.
          content:
            application/json:
              schema: { $ref: "#/components/schemas/ResultIndex" }
        "401": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }
        "409": { $ref: "#/components/responses/Error" }
  /v1/jobs/{id}/results/{file}:
    parameters:
      - $ref: "#/components/parameters/id"
      - name: file
        in: path
        required: true
        description: |
          `<image_id>.glb`, `<image_id>.obj`, `<image_id>.tets.json`,
          `stiffness.json`, `stiffness.glb`, `cameras.json`, `clicks.json`
          (schema `Clicks`: the fit's verdict on every click), `progress.jsonl`
          or `report.json` — the bytes `fauna fit` writes for the same input.
        schema: { type: string }
    get:
      tags: [jobs]
      summary: One result file.
      responses:
        "400": { $ref: "#/components/responses/Error" }
        "200":
          description: The file.
          content:
            model/gltf-binary: { schema: { type: string, format: binary } }
            model/obj: { schema: { type: string } }
            application/json: { schema: {} }
            application/x-ndjson: { schema: { type: string } }
        "401": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }
        "409": { $ref: "#/components/responses/Error" }

  /v1/priors:
    get:
      tags: [priors]
      summary: List priors.
      parameters:
        - { name: species, in: query, schema: { type: string } }
        - $ref: "#/components/parameters/limit"
        - $ref: "#/components/parameters/after"
      responses:
        "200":
          description: A page of priors.
          content:
            application/json:
              schema: { $ref: "#/components/schemas/PriorPage" }
        "400": { $ref: "#/components/responses/Error" }
        "401": { $ref: "#/components/responses/Error" }
    post:
      tags: [priors]
      summary: Keep a succeeded `proposed` job's stiffness as a named prior of a species.
      requestBody:
        required: true
        content:
          application/json:
            schema: { $ref: "#/components/schemas/PriorCreate" }
      responses:
        "201":
          description: The prior.
          headers:
            Location: { $ref: "#/components/headers/Location" }
          content:
            application/json:
              schema: { $ref: "#/components/schemas/Prior" }
        "400": { $ref: "#/components/responses/Error" }
        "401": { $ref: "#/components/responses/Error" }
        "403": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }
        "409": { $ref: "#/components/responses/Error" }
        "415": { $ref: "#/components/responses/Error" }
        "422": { $ref: "#/components/responses/Error" }
        "507": { $ref: "#/components/responses/Error" }
  /v1/priors/{id}:
    parameters:
      - $ref: "#/components/parameters/id"
    get:
      tags: [priors]
      summary: One prior.
      responses:
        "400": { $ref: "#/components/responses/Error" }
        "200":
          description: The prior.
          content:
            application/json:
              schema: { $ref: "#/components/schemas/Prior" }
        "401": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }
    delete:
      tags: [priors]
      summary: Delete a prior (409 while queued or running jobs use it).
      responses:
        "400": { $ref: "#/components/responses/Error" }
        "204": { description: Deleted. }
        "401": { $ref: "#/components/responses/Error" }
        "403": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }
        "409": { $ref: "#/components/responses/Error" }
        "507": { $ref: "#/components/responses/Error" }
  /v1/priors/{id}/stiffness.json:
    parameters:
      - $ref: "#/components/parameters/id"
    get:
      tags: [priors]
      summary: The prior's stiffness.json.
      responses:
        "400": { $ref: "#/components/responses/Error" }
        "200":
          description: stiffness.json (docs/design.md §2).
          content:
            application/json:
              schema: { $ref: "#/components/schemas/Stiffness" }
        "401": { $ref: "#/components/responses/Error" }
        "404": { $ref: "#/components/responses/Error" }

components:
  securitySchemes:
    bearer:
      type: http
      scheme: bearer
  parameters:
    id:
      name: id
      in: path
      required: true
      schema: { type: integer, format: int64 }
    limit:
      name: limit
      in: query
      schema: { type: integer, minimum: 1, maximum: 1000, default: 100 }
    after:
      name: after
      in: query
      description: Items with ids above this (the previous page's next_after).
      schema: { type: integer, format: int64 }
  headers:
    Location:
      description: The new resource.
      schema: { type: string }
  responses:
    Error:
      description: |
        An error. Codes: 400 malformed, malformed_json, invalid_query,
        invalid_path, invalid_header; 401 unauthorized, invalid_token; 403
        forbidden; 404 not_found; 405 method_not_allowed; 409
        template_in_use, prior_in_use, prior_exists, job_finished,
        job_not_succeeded, concurrent_change (on PostgreSQL, a request
        that committed first deleted or created a row this one uses:
        retry); 413 payload_too_large; 414 uri_too_long; 415
        unsupported_media_type; 431 headers_too_large;
        422 invalid_body, invalid_mesh, invalid_format, invalid_field,
        missing_mesh, invalid_annotations, invalid_photo, annotation_set_mismatch,
        invalid_image_ids, duplicate_image_ids, invalid_mode, invalid_solver, solver_unavailable,
        invalid_params, missing_prior, unexpected_prior, prior_mismatch,
        not_a_proposed_job, mesh_not_tetrahedralisable, preview_failed;
        500 internal; 503
        timeout, not_ready (details.reason "disk_full" when the disk is
        nearly full, "store_unreachable" when the file store does not
        answer), busy (with Retry-After: as many uploads as the server
        prepares at once are being prepared), mesh_limit (the tet mesher
        went over its time or memory limit), cancelled; 507 storage_full
        (the disk is full: nothing was stored, retry once space is freed).
      content:
        application/json:
          schema: { $ref: "#/components/schemas/Error" }
  schemas:
    Error:
      type: object
      required: [error]
      additionalProperties: false
      properties:
        error:
          type: object
          required: [code, message, details]
          additionalProperties: false
          properties:
            code: { type: string }
            message: { type: string }
            details: {}
    Status:
      type: object
      required: [status]
      properties:
        status: { type: string }
    Timestamp:
      type: string
      description: RFC 3339, UTC.
      pattern: "^[0-9]{4}-[0-9]{2}-[0-9]{2}T[0-9]{2}:[0-9]{2}:[0-9]{2}\\.[0-9]{3}Z$"
    NextAfter:
      type: [integer, "null"]
      description: The `after` of the next page, null on the last page.
    Label:
      type: string
      description: The name of a template or prior, or a prior's species; not blank.
      minLength: 1
      maxLength: 200
      pattern: '\S'
    TargetTets:
      type: integer
      minimum: 50
      maximum: 200000
      default: 1500
    Seed:
      type: integer
      minimum: 0
      maximum: 18446744073709551615
      default: 1
    MeshFormat:
      type: string
      description: A mesh format (any case in requests).
      enum: [obj, off, ply, gltf, glb]
    ImageId:
      type: string
      description: >-
        An image's id; it names the image's output files, so it has no `/`,
        `\`, control characters, and is not `.` or `..`.
      minLength: 1
      maxLength: 200
      pattern: '^[^/\\\x00-\x1f\x7f-\x9f]*$'
      not: { enum: [".", ".."] }
    Solver:
      type: string
      description: The convex solver of the bounded modes (`sdp` needs the cargo feature `sdp`).
      enum: [admm, sdp]
    Template:
      type: object
      additionalProperties: false
      required: [id, name, species, format, target_tets, seed, surface_vertices, surface_faces, tet_vertices, tets, mesh_sha256, report, created_at]
      properties:
        id: { type: integer }
        name: { type: string }
        species: { type: [string, "null"] }
        format: { type: string, enum: [obj, off, ply, gltf, glb] }
        target_tets: { type: integer }
        seed: { type: integer }
        surface_vertices: { type: integer }
        surface_faces: { type: integer }
        tet_vertices: { type: integer }
        tets: { type: integer }
        mesh_sha256: { type: string }
        report:
          type: object
          description: The report.json of `fauna prepare`.
          required: [surface_vertices, tets, max_rest_condition, embedding_affine_error, warnings]
        created_at: { $ref: "#/components/schemas/Timestamp" }
    TemplatePage:
      type: object
      required: [items, next_after]
      properties:
        items: { type: array, items: { $ref: "#/components/schemas/Template" } }
        next_after: { $ref: "#/components/schemas/NextAfter" }
    TetMesh:
      type: object
      required: [vertices, tets]
      properties:
        vertices:
          type: array
          items: { type: array, items: { type: number }, minItems: 3, maxItems: 3 }
        tets:
          type: array
          items: { type: array, items: { type: integer, minimum: 0 }, minItems: 4, maxItems: 4 }
    Click:
      type: object
      description: >-
        A template surface point seen at pixel (x, y), origin top-left, y
        down: a template `vertex`, or a point of a template `face` with
        barycentric `bary` that sum to 1 (within 1e-6), none below −1e-6.
        Ids are 0-based; a face is one of the fanned triangles
        (docs/design.md §2).
      required: [x, y]
      properties:
        vertex: { type: integer, minimum: 0, maximum: 4294967295 }
        face: { type: integer, minimum: 0, maximum: 4294967295 }
        bary: { type: array, items: { type: number }, minItems: 3, maxItems: 3 }
        x: { type: number }
        y: { type: number }
      oneOf:
        - { required: [vertex], properties: { face: false, bary: false } }
        - { required: [face, bary], properties: { vertex: false } }
    Annotations:
      type: object
      description: >-
        annotations.json (docs/design.md §2). Checked against the template:
        image ids are unique, vertex and face ids are the template's, and
        when an image's size is given its clicks lie in [0, width] ×
        [0, height].
      required: [version, images]
      properties:
        version: { type: integer, const: 1 }
        images:
          type: array
          minItems: 1
          items: { $ref: "#/components/schemas/AnnotatedImage" }
    AnnotatedImage:
      type: object
      description: One image of annotations.json and its clicks.
      required: [id, clicks]
      properties:
        id: { $ref: "#/components/schemas/ImageId" }
        width: { type: integer, minimum: 0, maximum: 4294967295 }
        height: { type: integer, minimum: 0, maximum: 4294967295 }
        clicks:
          type: array
          description: At least as many as a camera fit needs.
          minItems: 6
          items: { $ref: "#/components/schemas/Click" }
    AnnotationSet:
      type: object
      additionalProperties: false
      required: [id, template_id, name, images, clicks, image_ids, created_at]
      properties:
        id: { type: integer }
        template_id: { type: integer }
        name: { type: [string, "null"] }
        images: { type: integer }
        clicks: { type: integer }
        image_ids: { type: array, items: { type: string } }
        created_at: { $ref: "#/components/schemas/Timestamp" }
    AnnotationSetFull:
      type: object
      additionalProperties: false
      required: [id, template_id, name, images, clicks, annotations, photos, created_at]
      properties:
        id: { type: integer }
        template_id: { type: integer }
        name: { type: [string, "null"] }
        images: { type: integer }
        clicks: { type: integer }
        annotations: { $ref: "#/components/schemas/Annotations" }
        photos: { type: array, items: { type: string }, description: The image ids with a stored photo. }
        created_at: { $ref: "#/components/schemas/Timestamp" }
    Photo:
      type: object
      additionalProperties: false
      required: [image_id, content_type, bytes, sha256]
      properties:
        image_id: { type: string }
        content_type: { type: string, enum: [image/png, image/jpeg, image/webp] }
        bytes: { type: integer }
        sha256: { type: string, pattern: "^[0-9a-f]{64}$" }
    AnnotationSetPage:
      type: object
      required: [items, next_after]
      properties:
        items: { type: array, items: { $ref: "#/components/schemas/AnnotationSet" } }
        next_after: { $ref: "#/components/schemas/NextAfter" }
    Mode:
      type: string
      enum: [unbounded, uniform, proposed, prior]
    JobStatus:
      type: string
      enum: [queued, running, succeeded, failed, cancelled]
    ParamsInput:
      type: object
      additionalProperties: false
      description: Any of the fit parameters; the rest keep `fauna fit`'s defaults. `eta_min` is at most `eta_max`.
      properties:
        eps: { type: number, exclusiveMinimum: 0, default: 0.01 }
        lambda: { type: number, exclusiveMinimum: 0, default: 30 }
        eta_max: { type: number, exclusiveMinimum: 0, default: 0.5 }
        eta_min: { type: number, exclusiveMinimum: 0, default: 0.05 }
        steps: { type: integer, minimum: 1, maximum: 1000, default: 10 }
        max_iter: { type: integer, minimum: 1, maximum: 100000, default: 10 }
        tolerance: { type: number, minimum: 0, default: 0.001 }
        uniform_max: { type: number, exclusiveMinimum: 1.01, default: 2 }
        square_pixels: { type: boolean, default: false }
        robust:
          type: boolean
          default: true
          description: >-
            Robust cameras and clicks: wrong clicks are found, left out of the
            fit and flagged as suspect in clicks.json; false trusts every click.
    Params:
      type: object
      required: [eps, lambda, eta_max, eta_min, steps, max_iter, tolerance, uniform_max, square_pixels]
      properties:
        eps: { type: number }
        lambda: { type: number }
        eta_max: { type: number }
        eta_min: { type: number }
        steps: { type: integer }
        max_iter: { type: integer }
        tolerance: { type: number }
        uniform_max: { type: number }
        square_pixels: { type: boolean }
        robust: { type: boolean, description: "Jobs stored before the option existed read as true, the default (their fits ran before robust clicks existed)." }
    JobCreate:
      type: object
      additionalProperties: false
      required: [template_id, annotation_set_id, mode]
      properties:
        template_id: { type: integer, format: int64 }
        annotation_set_id: { type: integer, format: int64, description: An annotation set of the template. }
        image_ids:
          type: array
          minItems: 1
          uniqueItems: true
          items: { type: string }
          description: A subset of the set's images (default all).
        mode: { $ref: "#/components/schemas/Mode" }
        solver:
          $ref: "#/components/schemas/Solver"
          description: The solver of the bounded modes (the server's default, `admm`, when absent); not with `unbounded`.
        params: { $ref: "#/components/schemas/ParamsInput" }
        prior_id: { type: integer, format: int64, description: "Needed by, and only allowed with, mode `prior`; a prior of the same template." }
        max_attempts: { type: integer, minimum: 1, maximum: 100, default: 3 }
      allOf:
        - if: { properties: { mode: { const: prior } } }
          then: { required: [prior_id] }
          else: { not: { required: [prior_id] } }
        - if: { properties: { mode: { const: unbounded } } }
          then: { not: { required: [solver] } }
    JobEvent:
      description: One event of a job's stream (OpenAPI 3.1 gives the schema of each event).
      oneOf:
        - type: object
          required: [id, event, data]
          properties:
            id: { type: string, pattern: "^[0-9]+$" }
            event: { const: state }
            data:
              type: string
              contentMediaType: application/json
              contentSchema:
                type: object
                additionalProperties: false
                required: [status, attempt, error]
                properties:
                  status: { $ref: "#/components/schemas/JobStatus" }
                  attempt: { type: integer, minimum: 0 }
                  error: { type: [string, "null"] }
        - type: object
          required: [id, event, data]
          properties:
            id: { type: string, pattern: "^[0-9]+$" }
            event: { const: progress }
            data:
              type: string
              contentMediaType: application/json
              contentSchema:
                allOf: [{ $ref: "#/components/schemas/ProgressRecord" }]
                required: [attempt]
    Energy:
      type: object
      required: [deform, position, stiffness, total]
      properties:
        deform: { type: number }
        position: { type: number }
        stiffness: { type: number }
        total: { type: number }
    ProgressRecord:
      type: object
      description: One record per schedule step (docs/design.md §5).
      required: [step, of, iterations, stop_reason, energy, reprojection_rmse_px, max_distortion, max_distortion_over_bound, flipped_tets, stiffness, solver_status, seconds]
      properties:
        step: { type: integer, minimum: 1 }
        of: { type: integer, minimum: 1 }
        eta: { type: number }
        bound: { type: number }
        iterations: { type: integer }
        stop_reason: { type: string, enum: [converged, max_iter] }
        energy: { $ref: "#/components/schemas/Energy" }
        reprojection_rmse_px: { type: number }
        max_distortion: { type: number }
        max_distortion_over_bound: { type: number }
        flipped_tets: { type: integer }
        suspect_clicks: { type: integer, minimum: 0, description: Suspect clicks after this step, over all images (see Clicks). }
        stiffness:
          type: object
          required: [min, mean, max, nonzero]
          properties:
            min: { type: number }
            mean: { type: number }
            max: { type: number }
            nonzero: { type: integer }
        solver_status: { type: string }
        seconds: { type: number }
        attempt: { type: integer, description: Only in events. }
    Job:
      type: object
      additionalProperties: false
      required: [id, status, template_id, annotation_set_id, image_ids, mode, solver, params, prior_id, attempt, max_attempts, cancel_requested, error, progress, created_at, started_at, finished_at, updated_at]
      properties:
        id: { type: integer }
        status: { $ref: "#/components/schemas/JobStatus" }
        template_id: { type: integer }
        annotation_set_id: { type: integer }
        image_ids: { type: [array, "null"], items: { type: string } }
        mode: { $ref: "#/components/schemas/Mode" }
        solver: { $ref: "#/components/schemas/Solver" }
        params: { $ref: "#/components/schemas/Params" }
        prior_id: { type: [integer, "null"] }
        attempt: { type: integer, minimum: 0, description: "1 for the first run; each requeue after a lost worker adds one." }
        max_attempts: { type: integer }
        cancel_requested: { type: boolean }
        error: { type: [string, "null"] }
        progress:
          type: object
          required: [steps_done, steps_total, last]
          properties:
            steps_done: { type: integer }
            steps_total: { type: integer }
            last:
              oneOf:
                - { type: "null" }
                - { $ref: "#/components/schemas/ProgressRecord" }
        created_at: { $ref: "#/components/schemas/Timestamp" }
        started_at: { oneOf: [{ type: "null" }, { $ref: "#/components/schemas/Timestamp" }] }
        finished_at: { oneOf: [{ type: "null" }, { $ref: "#/components/schemas/Timestamp" }] }
        updated_at: { $ref: "#/components/schemas/Timestamp" }
    JobPage:
      type: object
      required: [items, next_after]
      properties:
        items: { type: array, items: { $ref: "#/components/schemas/Job" } }
        next_after: { $ref: "#/components/schemas/NextAfter" }
    ProgressList:
      type: object
      additionalProperties: false
      required: [job_id, attempt, records]
      properties:
        job_id: { type: integer }
        attempt: { type: integer }
        records: { type: array, items: { $ref: "#/components/schemas/ProgressRecord" } }
    ResultIndex:
      type: object
      additionalProperties: false
      required: [job_id, attempt, files]
      properties:
        job_id: { type: integer }
        attempt: { type: integer }
        files:
          type: array
          items:
            type: object
            additionalProperties: false
            required: [name, bytes, sha256, url]
            properties:
              name: { type: string }
              bytes: { type: integer }
              sha256: { type: string, pattern: "^[0-9a-f]{64}$" }
              url: { type: string }
    Clicks:
      type: object
      description: clicks.json, the fit's verdict on every click of every image.
      additionalProperties: false
      required: [images]
      properties:
        images:
          type: array
          items:
            type: object
            additionalProperties: false
            required: [id, clicks]
            properties:
              id: { type: string }
              clicks:
                type: array
                items: { $ref: "#/components/schemas/ClickVerdict" }
    ClickVerdict:
      type: object
      description: The fit's verdict on one click.
      additionalProperties: false
      required: [index, x, y, fitted_x, fitted_y, residual_px, weight, suspect]
      properties:
        index: { type: integer, minimum: 0, description: "The click's index among its image's clicks, as submitted." }
        x: { type: number }
        y: { type: number }
        fitted_x: { type: number, description: The pixel of the clicked surface point under the final camera and deformation. }
        fitted_y: { type: number }
        residual_px: { type: number, minimum: 0 }
        weight: { type: number, minimum: 0, maximum: 1, description: "The click's share of λ in the fit (0: left out as wrong; 1 without robust)." }
        suspect: { type: boolean, description: The fit could not reconcile this click with the others; check it. }
    Camera:
      type: object
      description: >-
        A weak-perspective camera, template units → pixels:
        (u, v) = (sx r₀·X + tx, sy r₁·X + ty) for the rows r of `rotation`;
        r₂ is the direction of view.
      additionalProperties: false
      required: [scale, rotation, translation]
      properties:
        scale: { type: array, items: { type: number }, minItems: 2, maxItems: 2 }
        rotation:
          type: array
          description: Row-major, a proper rotation.
          minItems: 3
          maxItems: 3
          items: { type: array, items: { type: number }, minItems: 3, maxItems: 3 }
        translation: { type: array, items: { type: number }, minItems: 2, maxItems: 2 }
    PreviewRequest:
      type: object
      additionalProperties: false
      required: [image]
      properties:
        image:
          allOf:
            - $ref: "#/components/schemas/AnnotatedImage"
            - properties:
                clicks: { maxItems: 500, description: "At most 500: a preview answers at once." }
        prior_id:
          type: [integer, "null"]
          format: int64
          description: >-
            The prior that bounds the fit; absent or null: the template's
            newest prior, or the fixed bound when it has none.
        token:
          type: [string, "null"]
          description: >-
            A previous answer's `token`: with the same image and prior, that
            fit is refined rather than fitted again from rest.
    Preview:
      type: object
      additionalProperties: false
      required: [prior_id, bound, tets, camera, surface, clicks, reprojection_rmse_px, seconds, token, refinements, converged]
      properties:
        prior_id: { type: [integer, "null"], description: The prior that bounded the fit. }
        bound:
          type: [number, "null"]
          description: Without a prior, every tet's bound max(‖A‖, ‖A⁻¹‖) (the `uniform` mode's last).
        tets: { type: integer, minimum: 1, description: The tets of the preview's coarse tet mesh. }
        camera: { $ref: "#/components/schemas/Camera" }
        surface:
          type: object
          additionalProperties: false
          required: [vertices, positions]
          properties:
            vertices: { type: integer, minimum: 0 }
            positions:
              type: string
              contentEncoding: base64
              description: >-
                The deformed template surface: `vertices` × (x, y, z)
                little-endian float32, template units, in the template's
                vertex order (its faces are mesh.glb's).
        clicks:
          type: array
          description: One verdict per click, in the order sent.
          items: { $ref: "#/components/schemas/ClickVerdict" }
        reprojection_rmse_px: { type: number, minimum: 0 }
        seconds: { type: number, minimum: 0, description: The server's time on this preview (not waiting for a thread). }
        token: { type: string, description: Send it with the same image to refine this fit. }
        refinements: { type: integer, minimum: 0, description: "Refinements of this fit so far (0: fitted from rest)." }
        converged:
          type: boolean
          description: >-
            Whether the last refinement converged at the full fit's
            tolerance, so that refining again changes little (false for a
            fit from rest).
    Stiffness:
      type: object
      description: stiffness.json (docs/design.md §2).
      required: [eps, tets, rest_vertices, s, bound, vertex_stiffness]
      properties:
        eps: { type: number }
        tets: { type: array }
        rest_vertices: { type: array }
        s: { type: array, items: { type: number } }
        bound: { type: array, items: { type: number } }
        vertex_stiffness: { type: array, items: { type: number } }
    PriorCreate:
      type: object
      additionalProperties: false
      required: [job_id, species, name]
      properties:
        job_id: { type: integer, format: int64, description: A succeeded `proposed` job. }
        species: { $ref: "#/components/schemas/Label" }
        name: { $ref: "#/components/schemas/Label" }
    Prior:
      type: object
      additionalProperties: false
      required: [id, species, name, job_id, template_id, tets, sha256, created_at]
      properties:
        id: { type: integer }
        species: { type: string }
        name: { type: string }
        job_id: { type: integer }
        template_id: { type: integer }
        tets: { type: integer }
        sha256: { type: string }
        created_at: { $ref: "#/components/schemas/Timestamp" }
    PriorPage:
      type: object
      required: [items, next_after]
      properties:
        items: { type: array, items: { $ref: "#/components/schemas/Prior" } }
        next_after: { $ref: "#/components/schemas/NextAfter" }
