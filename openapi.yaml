openapi: 3.1.0
info:
  title: rlqr
  description: |
    Learn robust linear controllers from demonstrations.

    ## Errors

    Every error answers with an RFC 9457 problem (`application/problem+json`, the ProblemDetail
    schema) whose `errors` names the fields at fault. Each operation lists the statuses it can
    answer; besides those, any request can meet:

    - 404 for a path that names no operation, and 405 (with `Allow`) for a method its path does
      not have;
    - 413 for a body larger than the limit, 415 for a `Content-Encoding` (send the bytes as they
      are), 501 for a `Transfer-Encoding` other than chunked, 400 for a request with both
      `Transfer-Encoding` and `Content-Length`.

    A 429 or 503 carries `Retry-After` (seconds); every response carries `X-Request-ID` (the
    client's, if it sent a sane one), which the service's log lines carry too.

    ## Generated clients

    openapi-python-client reads this document with the repository's openapi-python-client.yaml:
    it makes the PNG plots bytes, and keeps fields named `D` apart from the generated code's own
    variable `d` (its attribute for `D` is `d`).
  version: 0.1.0
paths:
  /v1/datasets:
    post:
      tags:
      - datasets
      summary: Create Dataset
      operationId: create_dataset
      security:
      - HTTPBearer: []
      parameters:
      - name: Idempotency-Key
        in: header
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          title: Idempotency-Key
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/DatasetCreate'
      responses:
        '201':
          description: Created (Location names it)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/DatasetOut'
          headers:
            Location:
              $ref: '#/components/headers/Location'
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '400':
          description: The body is not UTF-8 text (JSON that does not parse is a 422)
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '413':
          $ref: '#/components/responses/PayloadTooLarge'
        '415':
          $ref: '#/components/responses/UnsupportedMediaType'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
    get:
      tags:
      - datasets
      summary: List Datasets
      operationId: list_datasets
      security:
      - HTTPBearer: []
      parameters:
      - name: page_size
        in: query
        required: false
        schema:
          type: integer
          minimum: 1
          title: Page Size
      - name: page_token
        in: query
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          title: Page Token
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Page_DatasetOut_'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
  /v1/datasets/upload:
    post:
      tags:
      - datasets
      summary: Upload Dataset
      description: |-
        A dataset from a NumPy `.npz` or a CSV file: a multipart form with `name` and `file`,
        whose filename's extension decides the format.

        - `.npz` (`numpy.savez` or `savez_compressed`): either two arrays `states` (N, T+1, n) and
          `actions` (N, T, m), N trajectories of one length; or one pair per trajectory,
          `states_0`, `actions_0`, `states_1`, ... (lengths may differ, numbered from 0 without
          gaps). No other arrays; integers or floats, read as float64 (bool, complex, strings,
          dates and objects are refused). Each array's header is checked against the limits
          before its data is read.
        - `.csv` (UTF-8, a byte-order mark and CRLF allowed): the header
          `trajectory,step,x1..xn,u1..um`, one row per step t = 0..T of each trajectory, `step`
          counting 0, 1, 2, ... within it; the last row of a trajectory (step T) has empty action
          cells. A row out of order, repeated or missing is refused with its line.

        Every number must be finite; the limits are those of `POST /v1/datasets`. A refusal (422)
        names `file` or `name` and stores nothing.
      operationId: upload_dataset
      requestBody:
        content:
          multipart/form-data:
            schema:
              $ref: '#/components/schemas/Body_upload_dataset'
        required: true
      responses:
        '201':
          description: Created (Location names it)
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/DatasetOut'
          headers:
            Location:
              $ref: '#/components/headers/Location'
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '400':
          description: The multipart form could not be parsed
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '413':
          $ref: '#/components/responses/PayloadTooLarge'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
      security:
      - HTTPBearer: []
  /v1/datasets/{dataset_id}:
    get:
      tags:
      - datasets
      summary: Get Dataset
      operationId: get_dataset
      security:
      - HTTPBearer: []
      parameters:
      - name: dataset_id
        in: path
        required: true
        schema:
          type: string
          title: Dataset Id
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/DatasetOut'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
    delete:
      tags:
      - datasets
      summary: Delete Dataset
      description: |-
        Deletes the dataset, its trajectories and its finished fits with their controllers. Refused
        (409) while a fit on it is queued or running: cancel those first.
      operationId: delete_dataset
      security:
      - HTTPBearer: []
      parameters:
      - name: dataset_id
        in: path
        required: true
        schema:
          type: string
          title: Dataset Id
      responses:
        '204':
          description: Done; no body
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '409':
          description: 'A fit on the dataset is queued or running: cancel it first'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
  /v1/datasets/{dataset_id}/trajectories:
    get:
      tags:
      - datasets
      summary: List Trajectories
      operationId: list_trajectories
      security:
      - HTTPBearer: []
      parameters:
      - name: dataset_id
        in: path
        required: true
        schema:
          type: string
          title: Dataset Id
      - name: page_size
        in: query
        required: false
        schema:
          type: integer
          minimum: 1
          title: Page Size
      - name: page_token
        in: query
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          title: Page Token
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Page_TrajectoryIn_'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
  /v1/fits:
    post:
      tags:
      - fits
      summary: Create Fit
      operationId: create_fit
      security:
      - HTTPBearer: []
      parameters:
      - name: Idempotency-Key
        in: header
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          title: Idempotency-Key
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/FitCreate'
      responses:
        '202':
          description: 'Accepted: queued (Location names it)'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/FitOut'
          headers:
            Location:
              $ref: '#/components/headers/Location'
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '400':
          description: The body is not UTF-8 text (JSON that does not parse is a 422)
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          description: No dataset `dataset_id` for this tenant
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '413':
          $ref: '#/components/responses/PayloadTooLarge'
        '415':
          $ref: '#/components/responses/UnsupportedMediaType'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          description: Too many requests, or this tenant has as many queued or running
            fits as it may; see Retry-After
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
            Retry-After:
              $ref: '#/components/headers/Retry-After'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
    get:
      tags:
      - fits
      summary: List Fits
      operationId: list_fits
      security:
      - HTTPBearer: []
      parameters:
      - name: state
        in: query
        required: false
        schema:
          anyOf:
          - $ref: '#/components/schemas/FitState'
          - type: 'null'
          title: State
      - name: layer
        in: query
        required: false
        schema:
          anyOf:
          - $ref: '#/components/schemas/Layer'
          - type: 'null'
          title: Layer
      - name: dataset_id
        in: query
        required: false
        schema:
          anyOf:
          - type: string
            pattern: ^ds_[0-9a-f]{32}$
          - type: 'null'
          title: Dataset Id
      - name: batch_id
        in: query
        required: false
        schema:
          anyOf:
          - type: string
            pattern: ^bat_[0-9a-f]{32}$
          - type: 'null'
          title: Batch Id
      - name: tag
        in: query
        required: false
        schema:
          type: array
          items:
            type: string
          description: fits with this tag; repeat it for fits with all
          default: []
          title: Tag
        description: fits with this tag; repeat it for fits with all
      - name: filter
        in: query
        required: false
        schema:
          type: array
          items:
            type: string
          description: 'FIELD OP VALUE, OP one of = != < <= > >=; FIELD a final metric
            (train_loss, validation_loss, worst_case_cost, validation_cost, spectral_radius)
            or spec.PATH (a number or word of the spec: spec.seed, spec.optimizer.lr,
            spec.loss); repeat it for all'
          default: []
          title: Filter
        description: 'FIELD OP VALUE, OP one of = != < <= > >=; FIELD a final metric
          (train_loss, validation_loss, worst_case_cost, validation_cost, spectral_radius)
          or spec.PATH (a number or word of the spec: spec.seed, spec.optimizer.lr,
          spec.loss); repeat it for all'
      - name: sort
        in: query
        required: false
        schema:
          type: string
          maxLength: 200
          description: a FIELD as in filter, or created_at, name, state, layer; -
            first for descending; fits without the value come last
          default: created_at
          title: Sort
        description: a FIELD as in filter, or created_at, name, state, layer; - first
          for descending; fits without the value come last
      - name: page_size
        in: query
        required: false
        schema:
          type: integer
          minimum: 1
          title: Page Size
      - name: page_token
        in: query
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          title: Page Token
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Page_FitOut_'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
  /v1/fits/{fit_id}:
    get:
      tags:
      - fits
      summary: Get Fit
      operationId: get_fit
      security:
      - HTTPBearer: []
      parameters:
      - name: fit_id
        in: path
        required: true
        schema:
          type: string
          title: Fit Id
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/FitOut'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
    patch:
      tags:
      - fits
      summary: Update Fit
      description: 'Rename, retag or annotate a fit (in any state): the fields given
        replace the old ones.'
      operationId: update_fit
      security:
      - HTTPBearer: []
      parameters:
      - name: fit_id
        in: path
        required: true
        schema:
          type: string
          title: Fit Id
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/LabelsUpdate'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/FitOut'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '400':
          description: The body is not UTF-8 text (JSON that does not parse is a 422)
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '413':
          $ref: '#/components/responses/PayloadTooLarge'
        '415':
          $ref: '#/components/responses/UnsupportedMediaType'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
    delete:
      tags:
      - fits
      summary: Delete Fit
      description: |-
        Deletes the fit with its controller and metrics. Refused (409) while it runs: cancel it
        first.
      operationId: delete_fit
      security:
      - HTTPBearer: []
      parameters:
      - name: fit_id
        in: path
        required: true
        schema:
          type: string
          title: Fit Id
      responses:
        '204':
          description: Done; no body
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '409':
          description: 'The fit is running: cancel it first'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
  /v1/fits/{fit_id}/cancel:
    post:
      tags:
      - fits
      summary: Cancel Fit
      description: |-
        A queued fit is cancelled at once; a running one stops at its worker's next progress
        report (RLQR_PROGRESS_INTERVAL_SECONDS, 1 s by default) and the iteration under way, and
        keeps its parameters then as a partial controller. A finished fit is refused (409).
      operationId: cancel_fit
      security:
      - HTTPBearer: []
      parameters:
      - name: fit_id
        in: path
        required: true
        schema:
          type: string
          title: Fit Id
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/FitOut'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '409':
          description: The fit has finished already (succeeded, failed or cancelled)
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
  /v1/fits/{fit_id}/controller:
    get:
      tags:
      - fits
      summary: Get Controller
      description: |-
        The learned gain and model. `format=npz` (numpy.load) or `format=mat` (MATLAB, scipy.io):
        the same as a file of arrays K, A_bar, B_bar, Q, R (D, sigma and worst_case_cost when the
        fit has them), partial and spectral_radius.
      operationId: get_controller
      security:
      - HTTPBearer: []
      parameters:
      - name: fit_id
        in: path
        required: true
        schema:
          type: string
          title: Fit Id
      - name: format
        in: query
        required: false
        schema:
          $ref: '#/components/schemas/ControllerFormat'
          default: json
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ControllerOut'
            application/x-npz:
              schema:
                type: string
                format: binary
                contentMediaType: application/x-npz
            application/x-matlab-data:
              schema:
                type: string
                format: binary
                contentMediaType: application/x-matlab-data
          headers:
            Content-Disposition:
              $ref: '#/components/headers/Content-Disposition'
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '409':
          description: 'The fit has no controller yet: it has not succeeded, nor been
            cancelled after it ran'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
  /v1/fits/{fit_id}/metrics:
    get:
      tags:
      - fits
      summary: Get Metrics
      operationId: get_metrics
      security:
      - HTTPBearer: []
      parameters:
      - name: fit_id
        in: path
        required: true
        schema:
          type: string
          title: Fit Id
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/MetricsOut'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
  /v1/fits/{fit_id}/events:
    get:
      tags:
      - fits
      summary: Fit Events
      description: |-
        Server-sent events: `progress` (state, iteration and the new losses) as the fit runs,
        then one `end` event with the final state. If the key that opened the stream is revoked
        while it is open, the stream ends within half a second with one `revoked` event instead,
        `{"error": "the API key was revoked"}`, and nothing more of the fit. If the server shuts
        down, the stream ends within half a second with one `closing` event: connect again.
      operationId: fit_events
      security:
      - HTTPBearer: []
      parameters:
      - name: fit_id
        in: path
        required: true
        schema:
          type: string
          title: Fit Id
      responses:
        '200':
          description: 'Server-sent events, each `event: NAME` and one `data:` line
            of JSON: `progress` (FitProgressEvent) as the fit runs, then one `end`
            (FitEndEvent); or one `revoked` (FitRevokedEvent) if the key is revoked
            while the stream is open.'
          content:
            text/event-stream:
              schema:
                type: string
                description: 'Server-sent events, each `event: NAME` and one `data:`
                  line of JSON: `progress` (FitProgressEvent) as the fit runs, then
                  one `end` (FitEndEvent); or one `revoked` (FitRevokedEvent) if the
                  key is revoked while the stream is open.'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
  /v1/fits/{fit_id}/plot.png:
    get:
      tags:
      - fits
      summary: Fit Plot
      description: 'The loss curves so far: training and validation imitation loss
        per iteration.'
      operationId: fit_plot
      security:
      - HTTPBearer: []
      parameters:
      - name: fit_id
        in: path
        required: true
        schema:
          type: string
          title: Fit Id
      responses:
        '200':
          description: OK
          content:
            image/png:
              schema:
                type: string
                format: binary
                contentMediaType: image/png
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
  /v1/fits/{fit_id}/analysis:
    get:
      tags:
      - fits
      summary: Get Fit Analysis
      description: |-
        The controller's closed loop u = K x on the fit's model (A_bar, B_bar): its poles and
        spectral radius, the noise-free responses from each unit initial state and to a unit step on
        each input; with D, the same on `samples` models drawn from the set (the share stable, the
        spread of the spectral radii, the 5/50/95 % percentiles of |x_t| per step); with a dataset's
        ground truth, the expert's gain beside the learned one. 409 until the fit has a controller.
      operationId: get_fit_analysis
      security:
      - HTTPBearer: []
      parameters:
      - name: fit_id
        in: path
        required: true
        schema:
          type: string
          title: Fit Id
      - name: samples
        in: query
        required: false
        schema:
          type: integer
          maximum: 200
          minimum: 1
          description: 'models drawn from the fit''s set D (a fixed seed: the same
            ones on every call)'
          default: 100
          title: Samples
        description: 'models drawn from the fit''s set D (a fixed seed: the same ones
          on every call)'
      - name: horizon
        in: query
        required: false
        schema:
          type: integer
          maximum: 500
          minimum: 1
          description: steps of each closed-loop response
          default: 50
          title: Horizon
        description: steps of each closed-loop response
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/AnalysisOut'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '409':
          description: 'The fit has no controller yet: it has not succeeded, nor been
            cancelled after it ran'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
  /v1/fits/{fit_id}/plots/{kind}.png:
    get:
      tags:
      - fits
      summary: Get Fit Analysis Plot
      description: |-
        A PNG: `losses` (training and validation loss per iteration), `model_errors` (each
        parameter's and the gain's relative distance to the dataset's ground truth per iteration),
        both for any fit, so far; `response` (the responses of /analysis, with the band over the
        sampled models) and `poles` (the fit's model's, the sampled models' and the expert's poles
        with the unit circle), 409 until the fit has a controller.
      operationId: get_fit_analysis_plot
      security:
      - HTTPBearer: []
      parameters:
      - name: fit_id
        in: path
        required: true
        schema:
          type: string
          title: Fit Id
      - name: kind
        in: path
        required: true
        schema:
          $ref: '#/components/schemas/PlotKind'
      - name: samples
        in: query
        required: false
        schema:
          type: integer
          maximum: 200
          minimum: 1
          description: 'models drawn from the fit''s set D (a fixed seed: the same
            ones on every call)'
          default: 100
          title: Samples
        description: 'models drawn from the fit''s set D (a fixed seed: the same ones
          on every call)'
      - name: horizon
        in: query
        required: false
        schema:
          type: integer
          maximum: 500
          minimum: 1
          description: steps of each closed-loop response
          default: 50
          title: Horizon
        description: steps of each closed-loop response
      responses:
        '200':
          description: OK
          content:
            image/png:
              schema:
                type: string
                format: binary
                contentMediaType: image/png
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '409':
          description: 'The fit has no controller yet: it has not succeeded, nor been
            cancelled after it ran (the response and poles plots need it)'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
  /v1/batches:
    post:
      tags:
      - batches
      summary: Create Batch
      operationId: create_batch
      security:
      - HTTPBearer: []
      parameters:
      - name: Idempotency-Key
        in: header
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          title: Idempotency-Key
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/BatchCreate'
      responses:
        '202':
          description: 'Accepted: queued (Location names it)'
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/BatchCreated'
          headers:
            Location:
              $ref: '#/components/headers/Location'
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '400':
          description: The body is not UTF-8 text (JSON that does not parse is a 422)
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          description: No dataset `dataset_id` (of one of the fits) for this tenant
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '413':
          $ref: '#/components/responses/PayloadTooLarge'
        '415':
          $ref: '#/components/responses/UnsupportedMediaType'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          description: Too many requests, or the batch's fits would pass this tenant's
            cap on queued or running fits; see Retry-After
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
            Retry-After:
              $ref: '#/components/headers/Retry-After'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
    get:
      tags:
      - batches
      summary: List Batches
      operationId: list_batches
      security:
      - HTTPBearer: []
      parameters:
      - name: tag
        in: query
        required: false
        schema:
          type: array
          items:
            type: string
          description: batches with this tag; repeat it for all
          default: []
          title: Tag
        description: batches with this tag; repeat it for all
      - name: sort
        in: query
        required: false
        schema:
          $ref: '#/components/schemas/BatchSort'
          default: created_at
      - name: page_size
        in: query
        required: false
        schema:
          type: integer
          minimum: 1
          title: Page Size
      - name: page_token
        in: query
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          title: Page Token
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Page_BatchOut_'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
  /v1/batches/{batch_id}:
    get:
      tags:
      - batches
      summary: Get Batch
      operationId: get_batch
      security:
      - HTTPBearer: []
      parameters:
      - name: batch_id
        in: path
        required: true
        schema:
          type: string
          title: Batch Id
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/BatchDetail'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
    patch:
      tags:
      - batches
      summary: Update Batch
      description: 'Rename, retag or annotate a batch: the fields given replace the
        old ones.'
      operationId: update_batch
      security:
      - HTTPBearer: []
      parameters:
      - name: batch_id
        in: path
        required: true
        schema:
          type: string
          title: Batch Id
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/LabelsUpdate'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/BatchOut'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '400':
          description: The body is not UTF-8 text (JSON that does not parse is a 422)
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '413':
          $ref: '#/components/responses/PayloadTooLarge'
        '415':
          $ref: '#/components/responses/UnsupportedMediaType'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
  /v1/batches/{batch_id}/summary:
    get:
      tags:
      - batches
      summary: Get Batch Summary
      description: |-
        One row per fit: the values it was swept over, K, the final losses and costs, the
        duration; and the best fit by `best_by` (lowest). `format=csv`: the same as CSV, K as JSON
        in its cell.
      operationId: get_batch_summary
      security:
      - HTTPBearer: []
      parameters:
      - name: batch_id
        in: path
        required: true
        schema:
          type: string
          title: Batch Id
      - name: best_by
        in: query
        required: false
        schema:
          $ref: '#/components/schemas/Metric'
          default: validation_loss
      - name: format
        in: query
        required: false
        schema:
          $ref: '#/components/schemas/SummaryFormat'
          default: json
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/BatchSummary'
            text/csv:
              schema:
                type: string
          headers:
            Content-Disposition:
              $ref: '#/components/headers/Content-Disposition'
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
  /v1/batches/{batch_id}/cancel:
    post:
      tags:
      - batches
      summary: Cancel Batch
      description: |-
        Queued fits are cancelled at once, running ones stop at their worker's next progress
        report (1 s by default) and the iteration under way; finished ones stay as they are.
      operationId: cancel_batch
      security:
      - HTTPBearer: []
      parameters:
      - name: batch_id
        in: path
        required: true
        schema:
          type: string
          title: Batch Id
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/BatchDetail'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
  /v1/evaluations:
    post:
      tags:
      - evaluations
      summary: Create Evaluation
      description: |-
        The gain's spectral radius and stationary cost on the model, and with D its certified
        worst-case bound over the set. With fit_id, what the body leaves out is that fit's (its K,
        A_bar, B_bar, D, Q, R, sigma), and the evaluation is listed with the fit's. 429 with
        Retry-After while the tenant has as many evaluations queued or running in this API process as
        it may (RLQR_MAX_EVALUATIONS_PER_TENANT), 503 while the process has as many as it takes.
      operationId: create_evaluation
      security:
      - HTTPBearer: []
      requestBody:
        required: true
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/EvaluationCreate'
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/EvaluationOut'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '400':
          description: The body is not UTF-8 text (JSON that does not parse is a 422)
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          description: No fit `fit_id` for this tenant
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '409':
          description: 'The fit has no controller yet: it has not succeeded, nor been
            cancelled after it ran (the fit `fit_id`)'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '413':
          $ref: '#/components/responses/PayloadTooLarge'
        '415':
          $ref: '#/components/responses/UnsupportedMediaType'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          description: The database is busy, or this API process has as many evaluations
            running as it takes; see Retry-After
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
            Retry-After:
              $ref: '#/components/headers/Retry-After'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
    get:
      tags:
      - evaluations
      summary: List Evaluations
      operationId: list_evaluations
      security:
      - HTTPBearer: []
      parameters:
      - name: fit_id
        in: query
        required: false
        schema:
          anyOf:
          - type: string
            maxLength: 100
          - type: 'null'
          description: only this fit's evaluations
          title: Fit Id
        description: only this fit's evaluations
      - name: page_size
        in: query
        required: false
        schema:
          type: integer
          minimum: 1
          title: Page Size
      - name: page_token
        in: query
        required: false
        schema:
          anyOf:
          - type: string
          - type: 'null'
          title: Page Token
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Page_EvaluationOut_'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
  /v1/evaluations/{evaluation_id}:
    get:
      tags:
      - evaluations
      summary: Get Evaluation
      operationId: get_evaluation
      security:
      - HTTPBearer: []
      parameters:
      - name: evaluation_id
        in: path
        required: true
        schema:
          type: string
          title: Evaluation Id
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/EvaluationOut'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '401':
          $ref: '#/components/responses/Unauthorized'
        '404':
          $ref: '#/components/responses/NotFound'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '429':
          $ref: '#/components/responses/TooManyRequests'
        '503':
          $ref: '#/components/responses/ServiceUnavailable'
  /healthz:
    get:
      tags:
      - health
      summary: Alive
      description: 200 while the process answers (it reads nothing).
      operationId: alive
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Alive'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '422':
          $ref: '#/components/responses/InvalidRequest'
  /readyz:
    get:
      tags:
      - health
      summary: Ready
      description: |-
        200 when the database answers, its schema is at this code's newest migration and a
        worker's heartbeat is recent (RLQR_WORKER_SEEN_WITHIN_SECONDS); else 503. Checked at most
        once a second per API process (RLQR_READINESS_CACHE_SECONDS). With a valid key, the answer
        (the 503's problem too) has the `checks` and what each found; without one, only whether
        the service is ready (an invalid key: 401; a key the database is not there to check: as
        without one).
      operationId: ready
      responses:
        '200':
          description: OK
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Ready'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
        '422':
          $ref: '#/components/responses/InvalidRequest'
        '503':
          description: 'Not ready: the problem''s `checks`, as in the 200, say which
            check failed (database, migrations, workers)'
          headers:
            X-Request-ID:
              $ref: '#/components/headers/X-Request-ID'
            Retry-After:
              $ref: '#/components/headers/Retry-After'
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
components:
  schemas:
    Alive:
      properties:
        status:
          type: string
          title: Status
          description: 'ok: the process answers'
      type: object
      required:
      - status
      title: Alive
    AnalysisOut:
      properties:
        fit_id:
          type: string
          title: Fit Id
          description: the fit
        layer:
          type: string
          title: Layer
          description: the layer that produced K
        partial:
          type: boolean
          title: Partial
          description: true for a cancelled fit's controller (its last iteration's)
        K:
          items:
            items:
              type: number
            type: array
          type: array
          title: K
          description: the gain (m x n)
        poles:
          items:
            items:
              type: number
            type: array
            maxItems: 2
            minItems: 2
            description: '[real part, imaginary part]'
          type: array
          title: Poles
          description: eigenvalues of A_bar + B_bar K, largest modulus first
        spectral_radius:
          type: number
          title: Spectral Radius
          description: largest modulus of the poles
        stable:
          type: boolean
          title: Stable
          description: spectral_radius < 1
        horizon:
          type: integer
          title: Horizon
          description: steps of each response
        responses:
          $ref: '#/components/schemas/ResponsesOut'
          description: unit responses on the fit's model and their spread
        spread:
          anyOf:
          - $ref: '#/components/schemas/SpreadOut'
          - type: 'null'
          description: the gain on sampled models; null when the fit has no D
        expert:
          anyOf:
          - $ref: '#/components/schemas/ExpertOut'
          - type: 'null'
          description: null unless the fit's dataset has ground truth with the expert's
            gain K
      type: object
      required:
      - fit_id
      - layer
      - partial
      - K
      - poles
      - spectral_radius
      - stable
      - horizon
      - responses
      - spread
      - expert
      title: AnalysisOut
      description: |-
        How the fit's controller u = K x behaves: on the fit's own model (A_bar, B_bar of its
        result, in the data's units), on models sampled from its set D, and beside the expert.
    BackoffOut:
      properties:
        iteration:
          type: integer
          title: Iteration
          description: the iteration whose held-out loss diverged
        loss:
          type: number
          title: Loss
          description: that loss (past 10 times the best so far)
        best_loss:
          type: number
          title: Best Loss
          description: the best held-out loss before it
        best_iteration:
          type: integer
          title: Best Iteration
          description: 'where that was: the fit went back there'
        lr:
          type: number
          title: Lr
          description: the learning rate it went on with (half the one before)
      type: object
      required:
      - iteration
      - loss
      - best_loss
      - best_iteration
      - lr
      title: BackoffOut
      description: A divergence the fit recovered from by itself.
    BaselineOut:
      properties:
        K:
          anyOf:
          - items:
              items:
                type: number
              type: array
            type: array
          - type: 'null'
          title: K
          description: null when the method has no gain for these data
        action_error:
          anyOf:
          - type: number
          - type: 'null'
          title: Action Error
          description: the same measure as the controller's action_error, for this
            gain
      type: object
      required:
      - K
      - action_error
      title: BaselineOut
    BaselinesOut:
      properties:
        behaviour_cloning:
          $ref: '#/components/schemas/BaselineOut'
          description: K = argmin sum |u - K x|^2 (least squares)
        identified_lqr:
          $ref: '#/components/schemas/BaselineOut'
          description: the LQR gain of the identified model (A_hat, B_hat, Q, R)
      type: object
      required:
      - behaviour_cloning
      - identified_lqr
      title: BaselinesOut
    BatchCreate:
      properties:
        name:
          anyOf:
          - type: string
            maxLength: 200
            minLength: 1
            pattern: ^[^\x00-\x1f\x7f-\x9f\u200b\u202a-\u202e\u2060\u2066-\u2069\ufeff]*$
          - type: 'null'
          title: Name
          description: a name to show and sort by
        tags:
          items:
            type: string
            maxLength: 64
            minLength: 1
            pattern: ^[^\x00-\x1f\x7f-\x9f\u200b\u202a-\u202e\u2060\u2066-\u2069\ufeff\s]([^\x00-\x1f\x7f-\x9f\u200b\u202a-\u202e\u2060\u2066-\u2069\ufeff]*[^\x00-\x1f\x7f-\x9f\u200b\u202a-\u202e\u2060\u2066-\u2069\ufeff\s])?$
          type: array
          maxItems: 20
          title: Tags
          description: labels to find it by; kept sorted, once each
        notes:
          type: string
          maxLength: 10000
          pattern: ^[^\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\x9f]*$
          title: Notes
          description: free text
          default: ''
        fits:
          anyOf:
          - items:
              $ref: '#/components/schemas/FitCreate'
            type: array
            minItems: 1
          - type: 'null'
          title: Fits
          description: the fits, each a full fit spec (or give spec, and a sweep)
        spec:
          anyOf:
          - $ref: '#/components/schemas/FitCreate'
          - type: 'null'
          description: the spec every fit of the sweep starts from
        sweep:
          anyOf:
          - $ref: '#/components/schemas/Sweep'
          - type: 'null'
          description: 'the spec fields to vary and their values: one fit per combination'
      additionalProperties: false
      type: object
      title: BatchCreate
      description: Either explicit fits, or one spec and a sweep whose cartesian product
        gives the fits.
    BatchCreated:
      properties:
        id:
          type: string
          title: Id
          description: bat_...
        fit_ids:
          items:
            type: string
          type: array
          title: Fit Ids
          description: the batch's fits, in the order of fits or of the sweep's product
      type: object
      required:
      - id
      - fit_ids
      title: BatchCreated
    BatchDetail:
      properties:
        name:
          anyOf:
          - type: string
          - type: 'null'
          title: Name
          description: its label
        tags:
          items:
            type: string
          type: array
          title: Tags
          description: its tags, sorted
        notes:
          type: string
          title: Notes
          description: free text
        id:
          type: string
          title: Id
          description: bat_...
        created_at:
          type: string
          format: date-time
          title: Created At
          description: when it was submitted (UTC)
        counts:
          $ref: '#/components/schemas/StateCounts'
          description: its fits by state
        fit_count:
          type: integer
          title: Fit Count
          description: fits in the batch (deleted ones no longer count)
        fits:
          items:
            $ref: '#/components/schemas/FitOut'
          type: array
          title: Fits
          description: its fits, in submission order
      type: object
      required:
      - name
      - tags
      - notes
      - id
      - created_at
      - counts
      - fit_count
      - fits
      title: BatchDetail
    BatchOut:
      properties:
        name:
          anyOf:
          - type: string
          - type: 'null'
          title: Name
          description: its label
        tags:
          items:
            type: string
          type: array
          title: Tags
          description: its tags, sorted
        notes:
          type: string
          title: Notes
          description: free text
        id:
          type: string
          title: Id
          description: bat_...
        created_at:
          type: string
          format: date-time
          title: Created At
          description: when it was submitted (UTC)
        counts:
          $ref: '#/components/schemas/StateCounts'
          description: its fits by state
        fit_count:
          type: integer
          title: Fit Count
          description: fits in the batch (deleted ones no longer count)
      type: object
      required:
      - name
      - tags
      - notes
      - id
      - created_at
      - counts
      - fit_count
      title: BatchOut
    BatchSort:
      type: string
      enum:
      - created_at
      - -created_at
      - name
      - -name
      title: BatchSort
    BatchSummary:
      properties:
        batch_id:
          type: string
          title: Batch Id
          description: the batch
        swept:
          items:
            type: string
          type: array
          title: Swept
          description: the spec fields whose values differ between the batch's fits
        best_by:
          $ref: '#/components/schemas/Metric'
          description: the metric best_fit_id is lowest in
        best_fit_id:
          anyOf:
          - type: string
          - type: 'null'
          title: Best Fit Id
          description: 'the fit with the lowest best_by (null: none has it yet)'
        rows:
          items:
            $ref: '#/components/schemas/SummaryRow'
          type: array
          title: Rows
          description: one per fit, in submission order
      type: object
      required:
      - batch_id
      - swept
      - best_by
      - best_fit_id
      - rows
      title: BatchSummary
      description: One row per fit of the batch, the fields its fits differ in, and
        its best fit.
    Body_upload_dataset:
      properties:
        name:
          type: string
          maxLength: 200
          minLength: 1
          pattern: ^[^\x00-\x1f\x7f-\x9f\u200b\u202a-\u202e\u2060\u2066-\u2069\ufeff]*$
          title: Name
          description: a name to show
        file:
          type: string
          format: binary
          contentMediaType: application/octet-stream
          title: File
          description: .npz or .csv (see the formats in the docs)
      type: object
      required:
      - name
      - file
      title: Body_upload_dataset
    CandidateOut:
      properties:
        name:
          type: string
          title: Name
          description: learned, behaviour_cloning, identified_lqr, set_robust, or
            expert (with ground truth)
        K:
          anyOf:
          - items:
              items:
                type: number
              type: array
            type: array
          - type: 'null'
          title: K
          description: the gain, m x n; null when the data give none
        action_error:
          anyOf:
          - type: number
          - type: 'null'
          title: Action Error
          description: the held-out action error, as the controller's
        certified_worst_case_cost:
          anyOf:
          - type: number
          - type: 'null'
          title: Certified Worst Case Cost
          description: a bound on the cost for every model of the set; null with certificate_error
        certificate_error:
          anyOf:
          - type: string
          - type: 'null'
          title: Certificate Error
          description: why there is no certificate; null when there is
        stable_fraction:
          anyOf:
          - type: number
          - type: 'null'
          title: Stable Fraction
          description: the share of the drawn models the gain stabilises
        cost_quantiles:
          anyOf:
          - $ref: '#/components/schemas/CostQuantilesOut'
          - type: 'null'
          description: the cost over the drawn models
        true_cost:
          anyOf:
          - type: number
          - type: 'null'
          title: True Cost
          description: 'only with ground truth: the cost on the true nominal model
            (null if it is unstable)'
        true_stable:
          anyOf:
          - type: boolean
          - type: 'null'
          title: True Stable
          description: 'only with ground truth: whether it stabilises the truth'
        note:
          anyOf:
          - type: string
          - type: 'null'
          title: Note
          description: how the gain was made, where it matters
      type: object
      required:
      - name
      - K
      - action_error
      - certified_worst_case_cost
      - certificate_error
      - stable_fraction
      - cost_quantiles
      - true_cost
      - true_stable
      - note
      title: CandidateOut
      description: |-
        One gain judged on the evaluation set. Costs are stationary (average per step) under the
        fit's Q, R and sigma.
    CheckOut:
      properties:
        ok:
          type: boolean
          title: Ok
          description: whether the check passed
        detail:
          type: string
          title: Detail
          description: 'what it found: a reason where it failed'
      type: object
      required:
      - ok
      - detail
      title: CheckOut
    ConfidenceSet:
      properties:
        kind:
          type: string
          const: confidence
          title: Kind
          description: confidence
          default: confidence
        confidence:
          anyOf:
          - type: number
            exclusiveMaximum: 1.0
            exclusiveMinimum: 0.0
          - type: 'null'
          title: Confidence
          description: 'the set''s probability; null: the spec''s confidence'
      additionalProperties: false
      type: object
      title: ConfidenceSet
      description: 'The data''s confidence set: the identified model and D_hat (identify.py)
        at `confidence`.'
    ConfidenceSetOut:
      properties:
        kind:
          type: string
          const: confidence
          title: Kind
          description: confidence
          default: confidence
        confidence:
          anyOf:
          - type: number
            exclusiveMaximum: 1.0
            exclusiveMinimum: 0.0
          - type: 'null'
          title: Confidence
          description: 'the set''s probability; null: the spec''s confidence'
      additionalProperties: false
      type: object
      required:
      - kind
      - confidence
      title: ConfidenceSetOut
      description: 'The data''s confidence set: the identified model and D_hat (identify.py)
        at `confidence`.'
    ControllerFormat:
      type: string
      enum:
      - json
      - npz
      - mat
      title: ControllerFormat
    ControllerOut:
      properties:
        fit_id:
          type: string
          title: Fit Id
          description: the fit this is the controller of
        layer:
          $ref: '#/components/schemas/Layer'
          description: the layer that computed K
        partial:
          type: boolean
          title: Partial
          description: 'true for a cancelled fit''s controller: what it had learned
            when it stopped (the best iterate on the held-out demonstrations so far)'
        K:
          items:
            items:
              type: number
            type: array
          type: array
          title: K
          description: 'the gain, m x n: u = K x'
        A_bar:
          items:
            items:
              type: number
            type: array
          type: array
          title: A Bar
          description: the learned (or known) nominal model's A, n x n
        B_bar:
          items:
            items:
              type: number
            type: array
          type: array
          title: B Bar
          description: the learned (or known) nominal model's B, n x m
        D:
          anyOf:
          - items:
              items:
                type: number
              type: array
            type: array
          - type: 'null'
          title: D
          description: 'the uncertainty set {[A, B] : ([A, B] - [A_bar, B_bar]) D
            ([A, B] - [A_bar, B_bar])^T <= I}, (n + m) x (n + m); null when the fit
            has none'
        sigma:
          anyOf:
          - type: number
          - type: 'null'
          title: Sigma
          description: 'the noise scale: x'' = A x + B u + sigma w, w ~ N(0, I)'
        Q:
          items:
            items:
              type: number
            type: array
          type: array
          title: Q
          description: the state cost weight, n x n
        R:
          items:
            items:
              type: number
            type: array
          type: array
          title: R
          description: the action cost weight, m x m
        worst_case_cost:
          anyOf:
          - type: number
          - type: 'null'
          title: Worst Case Cost
          description: 'a certified bound on the stationary (average per step) cost
            of u = K x on every model in the fit''s own set D: the robust layer''s
            own bound, or for another layer the certificate of its gain over D; null
            without D or if the gain has no finite bound. A learned D is a parameter
            like A_bar: this is not a guarantee about the system that made the data
            (see robustness, over a set fixed by the data or the spec)'
        spectral_radius:
          type: number
          title: Spectral Radius
          description: 'the largest |eigenvalue| of A_bar + B_bar K, the nominal closed
            loop (< 1: stable)'
        validation_cost:
          anyOf:
          - type: number
          - type: 'null'
          title: Validation Cost
          description: 'only with a dataset''s ground truth: the summed cost over
            50 steps of u = K x on the true system, averaged over 200 runs, each with
            a model drawn from the true set, x_0 ~ N(0, I) and noise sigma w (the
            same draws for every gain: the paper''s Table 2 measure)'
        warnings:
          items:
            $ref: '#/components/schemas/WarningOut'
          type: array
          title: Warnings
          description: 'what to know about the gain, each with a stable code: worse
            than another candidate, destabilising the identified model, never moved,
            data that do not identify [A, B], ...'
        robustness:
          anyOf:
          - $ref: '#/components/schemas/RobustnessOut'
          - type: 'null'
          description: every candidate gain judged on the evaluation set, and the
            recommended one; null for results stored before it existed
        action_error:
          anyOf:
          - type: number
          - type: 'null'
          title: Action Error
          description: sqrt(sum |u - K x|^2 / sum |u|^2) over the held-out demonstrations
            (see action_error_on)
        action_error_on:
          anyOf:
          - type: string
          - type: 'null'
          title: Action Error On
          description: validation, or training when none were held out
        baselines:
          anyOf:
          - $ref: '#/components/schemas/BaselinesOut'
          - type: 'null'
          description: two gains to judge the learned one against
        identification:
          anyOf:
          - $ref: '#/components/schemas/IdentificationOut'
          - type: 'null'
          description: the model and confidence set identified from the training demonstrations
        uncertainty_radius:
          anyOf:
          - type: number
          - type: 'null'
          title: Uncertainty Radius
          description: largest spectral norm of [A, B] - [A_bar, B_bar] over the set
            D (null without D)
        relative_uncertainty_radius:
          anyOf:
          - type: number
          - type: 'null'
          title: Relative Uncertainty Radius
          description: the same in the fit's normalised units, relative to |[A_bar,
            B_bar]|
        D_shrink_factor:
          anyOf:
          - type: number
          - type: 'null'
          title: D Shrink Factor
          description: 'what the identified D was multiplied by to make the robust
            program solvable (1: not)'
        started_from:
          anyOf:
          - type: string
          - type: 'null'
          title: Started From
          description: 'where A_bar, B_bar started: the identified model, the model
            whose LQR gain is the behaviour-cloned one, or the given values'
        backoffs:
          anyOf:
          - items:
              $ref: '#/components/schemas/BackoffOut'
            type: array
          - type: 'null'
          title: Backoffs
          description: the divergences the fit went back from, with half the learning
            rate each time
        data_checks:
          anyOf:
          - $ref: '#/components/schemas/DataChecksOut'
          - type: 'null'
          description: 'what the checks of the demonstrations found: clipped actions,
            a late expert, noisy states; null for results stored before them'
        best_iteration:
          anyOf:
          - type: integer
          - type: 'null'
          title: Best Iteration
          description: the iteration whose parameters these are (the lowest held-out
            loss); null when the fit ran no iteration
        steps_shortened:
          anyOf:
          - type: integer
          - type: 'null'
          title: Steps Shortened
          description: iterations whose step the layer could not solve, taken again
            smaller
        steps_rejected:
          anyOf:
          - type: integer
          - type: 'null'
          title: Steps Rejected
          description: 'iterations whose step was given up after max_step_retries:
            the fit stayed where it was'
      type: object
      required:
      - fit_id
      - layer
      - partial
      - K
      - A_bar
      - B_bar
      - D
      - sigma
      - Q
      - R
      - worst_case_cost
      - spectral_radius
      - validation_cost
      - warnings
      - robustness
      - action_error
      - action_error_on
      - baselines
      - identification
      - uncertainty_radius
      - relative_uncertainty_radius
      - D_shrink_factor
      - started_from
      - backoffs
      - data_checks
      - best_iteration
      - steps_shortened
      - steps_rejected
      title: ControllerOut
      description: |-
        The learned gain (u = K x, in the demonstrations' units) and the model it was computed
        from: the iterate with the lowest held-out loss, not necessarily the last.
    CostQuantilesOut:
      properties:
        p50:
          anyOf:
          - type: number
          - type: 'null'
          title: P50
          description: the median
        p90:
          anyOf:
          - type: number
          - type: 'null'
          title: P90
          description: the 90th percentile
        max:
          anyOf:
          - type: number
          - type: 'null'
          title: Max
          description: the largest
      type: object
      required:
      - p50
      - p90
      - max
      title: CostQuantilesOut
      description: |-
        Of the stationary cost over the models drawn from the set; null where the models at that
        quantile are not stabilised (the cost is infinite).
    DStructure:
      type: string
      enum:
      - diagonal
      - full
      title: DStructure
      description: how a learned D is parameterised
    DataCheckOut:
      properties:
        found:
          type: boolean
          title: Found
          description: whether the check found the defect
        message:
          type: string
          title: Message
          description: what it found, or why not, with the figures
        conclusive:
          anyOf:
          - type: boolean
          - type: 'null'
          title: Conclusive
          description: 'whether the data sufficed for a verdict (null: always)'
      type: object
      required:
      - found
      - message
      - conclusive
      title: DataCheckOut
    DataChecksOut:
      properties:
        saturated_actions:
          $ref: '#/components/schemas/SaturationCheckOut'
          description: actions clipped at an actuator's bound
        delayed_expert:
          $ref: '#/components/schemas/DelayCheckOut'
          description: an expert that acts on an older state
        noisy_states:
          $ref: '#/components/schemas/DataCheckOut'
          description: states recorded with measurement noise
        action_delay:
          type: integer
          title: Action Delay
          description: the spec's action_delay, applied to the policy's pairs
      type: object
      required:
      - saturated_actions
      - delayed_expert
      - noisy_states
      - action_delay
      title: DataChecksOut
      description: What the checks of the demonstrations found (docs/fitting.md, "Data
        that lie").
    DatasetCreate:
      properties:
        name:
          type: string
          maxLength: 200
          minLength: 1
          pattern: ^[^\x00-\x1f\x7f-\x9f\u200b\u202a-\u202e\u2060\u2066-\u2069\ufeff]*$
          title: Name
          description: a name to show
        trajectories:
          items:
            $ref: '#/components/schemas/TrajectoryIn'
          type: array
          minItems: 1
          title: Trajectories
          description: the demonstrations
        ground_truth:
          anyOf:
          - $ref: '#/components/schemas/GroundTruth'
          - type: 'null'
          description: the system they came from, if known (synthetic benchmarks)
      additionalProperties: false
      type: object
      required:
      - name
      - trajectories
      title: DatasetCreate
    DatasetOut:
      properties:
        id:
          type: string
          title: Id
          description: ds_...
        name:
          type: string
          title: Name
          description: as given
        n:
          type: integer
          title: N
          description: states per step
        m:
          type: integer
          title: M
          description: actions per step
        trajectory_count:
          type: integer
          title: Trajectory Count
          description: how many trajectories
        lengths:
          items:
            type: integer
          type: array
          title: Lengths
          description: each trajectory's number of actions T
        has_ground_truth:
          type: boolean
          title: Has Ground Truth
          description: whether the true system was given (synthetic benchmarks)
        created_at:
          type: string
          format: date-time
          title: Created At
          description: when it was stored (UTC)
      type: object
      required:
      - id
      - name
      - n
      - m
      - trajectory_count
      - lengths
      - has_ground_truth
      - created_at
      title: DatasetOut
    DelayCheckOut:
      properties:
        found:
          type: boolean
          title: Found
          description: whether the check found the defect
        message:
          type: string
          title: Message
          description: what it found, or why not, with the figures
        conclusive:
          anyOf:
          - type: boolean
          - type: 'null'
          title: Conclusive
          description: 'whether the data sufficed for a verdict (null: always)'
        delay:
          type: integer
          title: Delay
          description: 'the steps the expert appears to act late (0: not late)'
      type: object
      required:
      - found
      - message
      - conclusive
      - delay
      title: DelayCheckOut
    EllipsoidSet:
      properties:
        kind:
          type: string
          const: ellipsoid
          title: Kind
          description: ellipsoid
        A_bar:
          items:
            items:
              type: number
            type: array
          type: array
          title: A Bar
          description: the set's centre A, n x n
        B_bar:
          items:
            items:
              type: number
            type: array
          type: array
          title: B Bar
          description: the set's centre B, n x m
        D:
          items:
            items:
              type: number
            type: array
          type: array
          title: D
          description: the set's shape, (n+m) x (n+m), symmetric positive definite
      additionalProperties: false
      type: object
      required:
      - kind
      - A_bar
      - B_bar
      - D
      title: EllipsoidSet
      description: |-
        A set the user gives, in the demonstrations' units:
        {[A, B] : ([A, B] - [A_bar, B_bar]) D ([A, B] - [A_bar, B_bar])^T <= I}.
    EvaluationCreate:
      properties:
        fit_id:
          anyOf:
          - type: string
            maxLength: 100
            pattern: ^[^\x00]*$
          - type: 'null'
          title: Fit Id
          description: 'evaluate this fit''s gain: what is not given is the fit''s'
        K:
          anyOf:
          - items:
              items:
                type: number
              type: array
              minItems: 1
            type: array
            minItems: 1
          - type: 'null'
          title: K
          description: 'the gain, m x n (u = K x); default: the fit''s'
        A:
          anyOf:
          - items:
              items:
                type: number
              type: array
              minItems: 1
            type: array
            minItems: 1
          - type: 'null'
          title: A
          description: one model's A (with B)
        B:
          anyOf:
          - items:
              items:
                type: number
              type: array
              minItems: 1
            type: array
            minItems: 1
          - type: 'null'
          title: B
          description: one model's B (with A)
        A_bar:
          anyOf:
          - items:
              items:
                type: number
              type: array
              minItems: 1
            type: array
            minItems: 1
          - type: 'null'
          title: A Bar
          description: a nominal model's A (with B_bar, and D for the certificate)
        B_bar:
          anyOf:
          - items:
              items:
                type: number
              type: array
              minItems: 1
            type: array
            minItems: 1
          - type: 'null'
          title: B Bar
          description: a nominal model's B
        D:
          anyOf:
          - items:
              items:
                type: number
              type: array
              minItems: 1
            type: array
            minItems: 1
          - type: 'null'
          title: D
          description: 'the uncertainty set of A_bar, B_bar: gives the certified worst-case
            bound'
        Q:
          anyOf:
          - items:
              items:
                type: number
              type: array
              minItems: 1
            type: array
            minItems: 1
          - type: 'null'
          title: Q
          description: 'the state cost weight (default: the fit''s, or identity)'
        R:
          anyOf:
          - items:
              items:
                type: number
              type: array
              minItems: 1
            type: array
            minItems: 1
          - type: 'null'
          title: R
          description: 'the action cost weight (default: the fit''s, or identity)'
        sigma:
          anyOf:
          - type: number
            exclusiveMinimum: 0.0
          - type: 'null'
          title: Sigma
          description: 'the noise''s scale; default: the fit''s, or 1'
      additionalProperties: false
      type: object
      title: EvaluationCreate
      description: |-
        A gain and a system: one model [A, B], or a nominal model A_bar, B_bar with its uncertainty
        D. With fit_id, what is not given is that fit's: its K, and its model A_bar, B_bar, D (when
        neither A nor B is given), Q, R and sigma.
    EvaluationOut:
      properties:
        spectral_radius:
          type: number
          title: Spectral Radius
          description: the largest |eigenvalue| of A + B K on the model given
        stable:
          type: boolean
          title: Stable
          description: spectral_radius < 1
        stationary_cost:
          anyOf:
          - type: number
          - type: 'null'
          title: Stationary Cost
          description: average cost per step on the nominal model; null if unstable
        worst_case_bound:
          anyOf:
          - type: number
          - type: 'null'
          title: Worst Case Bound
          description: certified bound over the set (with D); null if no certificate
            exists, or if the solver could not settle it (then worst_case_error says
            why)
        worst_case_error:
          anyOf:
          - type: string
          - type: 'null'
          title: Worst Case Error
          description: why the certificate could not be computed; null when it was,
            or without D
        id:
          type: string
          title: Id
          description: ev_...
        fit_id:
          anyOf:
          - type: string
          - type: 'null'
          title: Fit Id
          description: the fit whose gain (and model) it evaluated, if any
        created_at:
          type: string
          format: date-time
          title: Created At
          description: when it was made (UTC)
        request:
          additionalProperties: true
          type: object
          title: Request
          description: the model and gain evaluated, as given or taken from the fit
      type: object
      required:
      - spectral_radius
      - stable
      - stationary_cost
      - worst_case_bound
      - worst_case_error
      - id
      - fit_id
      - created_at
      - request
      title: EvaluationOut
      description: 'A stored evaluation: its answer, what it was of, and when.'
    EvaluationSetOut:
      properties:
        kind:
          type: string
          title: Kind
          description: confidence, relative or ellipsoid (the spec's robustness.set.kind)
        description:
          type: string
          title: Description
          description: the set in words
        A_bar:
          items:
            items:
              type: number
            type: array
          type: array
          title: A Bar
          description: the set's centre A, n x n
        B_bar:
          items:
            items:
              type: number
            type: array
          type: array
          title: B Bar
          description: the set's centre B, n x m
        D:
          items:
            items:
              type: number
            type: array
          type: array
          title: D
          description: the set's shape, (n + m) x (n + m)
        confidence:
          anyOf:
          - type: number
          - type: 'null'
          title: Confidence
          description: the confidence kind's probability; null otherwise
        relative:
          anyOf:
          - $ref: '#/components/schemas/RelativeWidthsOut'
          - type: 'null'
          description: the relative kind's widths; null otherwise
        certified_on:
          type: string
          title: Certified On
          description: 'where the certificates hold: the set, or (relative) an ellipsoid
            that contains the box'
        sampled_on:
          type: string
          title: Sampled On
          description: 'where the models were drawn: the set, or (relative) the box'
      type: object
      required:
      - kind
      - description
      - A_bar
      - B_bar
      - D
      - confidence
      - relative
      - certified_on
      - sampled_on
      title: EvaluationSetOut
      description: |-
        The set every candidate is judged on, in the demonstrations' units:
        {[A, B] : ([A, B] - [A_bar, B_bar]) D ([A, B] - [A_bar, B_bar])^T <= I}.
    ExpertOut:
      properties:
        K_expert:
          items:
            items:
              type: number
            type: array
          type: array
          title: K Expert
          description: the ground truth's gain K* (u = K* x)
        relative_error:
          type: number
          title: Relative Error
          description: '|K - K*| / |K*| (Frobenius norms; |K - K*| if K* = 0)'
        expert_poles:
          items:
            items:
              type: number
            type: array
            maxItems: 2
            minItems: 2
            description: '[real part, imaginary part]'
          type: array
          title: Expert Poles
          description: eigenvalues of A* + B* K* on the true nominal model, largest
            modulus first
        poles_on_true_model:
          items:
            items:
              type: number
            type: array
            maxItems: 2
            minItems: 2
            description: '[real part, imaginary part]'
          type: array
          title: Poles On True Model
          description: eigenvalues of A* + B* K, the learned gain on the true nominal
            model
        spectral_radius_on_true_model:
          type: number
          title: Spectral Radius On True Model
          description: largest modulus of poles_on_true_model
      type: object
      required:
      - K_expert
      - relative_error
      - expert_poles
      - poles_on_true_model
      - spectral_radius_on_true_model
      title: ExpertOut
      description: The learned gain beside the expert's, from the dataset's ground
        truth.
    FieldError:
      properties:
        field:
          description: 'the field at fault, as the request names it: trajectories[0].states'
          title: Field
          type: string
        message:
          description: what is wrong with it
          title: Message
          type: string
      required:
      - field
      - message
      title: FieldError
      type: object
    FitCreate:
      properties:
        name:
          anyOf:
          - type: string
            maxLength: 200
            minLength: 1
            pattern: ^[^\x00-\x1f\x7f-\x9f\u200b\u202a-\u202e\u2060\u2066-\u2069\ufeff]*$
          - type: 'null'
          title: Name
          description: a name to show and sort by
        tags:
          items:
            type: string
            maxLength: 64
            minLength: 1
            pattern: ^[^\x00-\x1f\x7f-\x9f\u200b\u202a-\u202e\u2060\u2066-\u2069\ufeff\s]([^\x00-\x1f\x7f-\x9f\u200b\u202a-\u202e\u2060\u2066-\u2069\ufeff]*[^\x00-\x1f\x7f-\x9f\u200b\u202a-\u202e\u2060\u2066-\u2069\ufeff\s])?$
          type: array
          maxItems: 20
          title: Tags
          description: labels to find it by; kept sorted, once each
        notes:
          type: string
          maxLength: 10000
          pattern: ^[^\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\x9f]*$
          title: Notes
          description: free text
          default: ''
        layer:
          $ref: '#/components/schemas/Layer'
          description: robust (LMI-Robust-LQR), lmi (LMI-LQR), dare (exact Riccati
            LQR), finite_horizon
          default: robust
        learn:
          anyOf:
          - items:
              $ref: '#/components/schemas/ParameterName'
            type: array
          - type: 'null'
          title: Learn
          description: 'the learned parameters; default: A_bar, B_bar (and D for the
            robust layer), less the known ones'
        known:
          $ref: '#/components/schemas/ParameterValues'
          description: fixed values; a parameter neither known nor learned is identified
            from the data (A_bar, B_bar, sigma, D) or the identity (Q, R)
        init:
          $ref: '#/components/schemas/ParameterValues'
          description: 'initial values of learned parameters; default: the identified
            model and confidence set'
        D_structure:
          $ref: '#/components/schemas/DStructure'
          description: 'how a learned D is parameterised: full (L L^T, L lower triangular
            with a positive diagonal) or diagonal (a diagonal D; an init.D must then
            be diagonal)'
          default: full
        loss:
          $ref: '#/components/schemas/Loss'
          description: 'action: the gain''s actions on the demonstrated states; trajectory:
            the paper''s rollouts of the learned model against the demonstrations'
          default: action
        confidence:
          type: number
          exclusiveMaximum: 1.0
          exclusiveMinimum: 0.0
          title: Confidence
          description: the probability of the identified confidence set D_hat
          default: 0.95
        optimizer:
          $ref: '#/components/schemas/OptimizerSpec'
          description: the optimiser and its settings
        batch_size:
          type: integer
          maximum: 4096
          minimum: 1
          title: Batch Size
          description: demonstrations drawn (without replacement) per iteration
          default: 16
        iterations:
          type: integer
          maximum: 10000
          minimum: 0
          title: Iterations
          description: optimiser steps; 0 evaluates the starting parameters. The result
            is the iterate with the lowest validation loss (training loss without
            validation data)
          default: 200
        seed:
          type: integer
          exclusiveMaximum: 9223372036854775808
          minimum: 0
          title: Seed
          description: 'seeds the validation split and the minibatches: the same spec,
            data and seed give the same result'
          default: 0
        validation_fraction:
          type: number
          exclusiveMaximum: 1.0
          minimum: 0.0
          title: Validation Fraction
          description: the share of the demonstrations held out for validation (rounded;
            at least one is kept for training)
          default: 0.2
        horizon:
          anyOf:
          - type: integer
            maximum: 10000
            minimum: 1
          - type: 'null'
          title: Horizon
          description: 'the finite_horizon layer''s plan length in steps; null: the
            longest demonstration''s length. Other layers ignore it'
        action_delay:
          type: integer
          maximum: 100
          minimum: 0
          title: Action Delay
          description: 'steps the expert acts late: the policy imitates u_(t+k) =
            K x_t (the model is still identified from x_(t+1) = A x_t + B u_t); needs
            the action loss'
          default: 0
        robustness:
          $ref: '#/components/schemas/RobustnessSpec'
          description: the set the candidate gains are compared on, the draws, and
            the recommendation's objective
        max_step_retries:
          type: integer
          maximum: 20
          minimum: 0
          title: Max Step Retries
          description: how often a step that makes the layer fail (an infeasible program,
            a non-finite loss) is retaken from the previous parameters with half the
            learning rate before it is skipped
          default: 5
        dataset_id:
          anyOf:
          - type: string
            maxLength: 100
            pattern: ^[^\x00]*$
          - type: 'null'
          title: Dataset Id
          description: the stored dataset to fit (or give trajectories)
        trajectories:
          anyOf:
          - items:
              $ref: '#/components/schemas/TrajectoryIn'
            type: array
            minItems: 1
          - type: 'null'
          title: Trajectories
          description: demonstrations inline, stored as a dataset (or give dataset_id)
        priority:
          type: integer
          maximum: 100
          minimum: -100
          title: Priority
          description: workers take higher priorities first, then the oldest
          default: 0
      additionalProperties: false
      type: object
      title: FitCreate
      description: |-
        A fit spec plus where its data is (a stored dataset, or trajectories inline), its queue
        priority and its labels.
    FitEndEvent:
      type: object
      description: '`event: end`, the last: the fit''s final state (`deleted` if it
        was deleted meanwhile, then without `error`) and its error (null unless it
        failed)'
      properties:
        state:
          anyOf:
          - $ref: '#/components/schemas/FitState'
          - const: deleted
          description: the fit's final state, or deleted
        error:
          type:
          - string
          - 'null'
          description: why it failed; null otherwise
      required:
      - state
    FitOut:
      properties:
        name:
          anyOf:
          - type: string
          - type: 'null'
          title: Name
          description: its label
        tags:
          items:
            type: string
          type: array
          title: Tags
          description: its tags, sorted
        notes:
          type: string
          title: Notes
          description: free text
        id:
          type: string
          title: Id
          description: fit_...
        state:
          $ref: '#/components/schemas/FitState'
          description: queued, running, succeeded, failed or cancelled
        layer:
          $ref: '#/components/schemas/Layer'
          description: the layer the spec asks for
        dataset_id:
          type: string
          title: Dataset Id
          description: the demonstrations it fits
        batch_id:
          anyOf:
          - type: string
          - type: 'null'
          title: Batch Id
          description: the batch it belongs to, if any
        progress:
          $ref: '#/components/schemas/Progress'
          description: iterations run of total; on a failed or cancelled fit, how
            far it got
        attempts:
          type: integer
          title: Attempts
          description: workers' claims of it so far; a worker that dies costs one
        max_attempts:
          type: integer
          title: Max Attempts
          description: claims lost to dead workers after which it fails
        error:
          anyOf:
          - type: string
          - type: 'null'
          title: Error
          description: why it failed; null otherwise
        spec:
          $ref: '#/components/schemas/FitSpec'
          description: 'the spec as run: every field, defaults filled in'
        created_at:
          type: string
          format: date-time
          title: Created At
          description: when it was queued (UTC)
        started_at:
          anyOf:
          - type: string
            format: date-time
          - type: 'null'
          title: Started At
          description: when its last attempt started
        finished_at:
          anyOf:
          - type: string
            format: date-time
          - type: 'null'
          title: Finished At
          description: when it ended (UTC)
        duration_seconds:
          anyOf:
          - type: number
          - type: 'null'
          title: Duration Seconds
          description: finished_at - started_at, once finished
      type: object
      required:
      - name
      - tags
      - notes
      - id
      - state
      - layer
      - dataset_id
      - batch_id
      - progress
      - attempts
      - max_attempts
      - error
      - spec
      - created_at
      - started_at
      - finished_at
      - duration_seconds
      title: FitOut
      description: 'A fit: its spec, labels, state and progress (the result is at
        /controller).'
    FitProgressEvent:
      type: object
      description: '`event: progress`: the fit''s state and how far it is, and its
        new losses'
      properties:
        state:
          $ref: '#/components/schemas/FitState'
          description: the fit's state now
        iteration:
          type: integer
          description: iterations run
        total:
          type: integer
          description: iterations asked for
        phase:
          type:
          - string
          - 'null'
          description: what a running fit is doing (preparing, training, judging candidates);
            null when it is not running
        losses:
          type: array
          items:
            type: object
            properties:
              iteration:
                type: integer
              train_loss:
                type: number
              validation_loss:
                type:
                - number
                - 'null'
            required:
            - iteration
            - train_loss
            - validation_loss
          description: the iterations recorded since the previous event
      required:
      - state
      - iteration
      - total
      - losses
    FitRevokedEvent:
      type: object
      description: '`event: revoked`, the last: the key that opened the stream was
        revoked'
      properties:
        error:
          type: string
          description: the API key was revoked
      required:
      - error
    FitSpec:
      properties:
        layer:
          $ref: '#/components/schemas/Layer'
          description: robust (LMI-Robust-LQR), lmi (LMI-LQR), dare (exact Riccati
            LQR), finite_horizon
          default: robust
        learn:
          anyOf:
          - items:
              $ref: '#/components/schemas/ParameterName'
            type: array
          - type: 'null'
          title: Learn
          description: 'the learned parameters; default: A_bar, B_bar (and D for the
            robust layer), less the known ones'
        known:
          $ref: '#/components/schemas/ParameterValues'
          description: fixed values; a parameter neither known nor learned is identified
            from the data (A_bar, B_bar, sigma, D) or the identity (Q, R)
        init:
          $ref: '#/components/schemas/ParameterValues'
          description: 'initial values of learned parameters; default: the identified
            model and confidence set'
        D_structure:
          $ref: '#/components/schemas/DStructure'
          description: 'how a learned D is parameterised: full (L L^T, L lower triangular
            with a positive diagonal) or diagonal (a diagonal D; an init.D must then
            be diagonal)'
          default: full
        loss:
          $ref: '#/components/schemas/Loss'
          description: 'action: the gain''s actions on the demonstrated states; trajectory:
            the paper''s rollouts of the learned model against the demonstrations'
          default: action
        confidence:
          type: number
          exclusiveMaximum: 1.0
          exclusiveMinimum: 0.0
          title: Confidence
          description: the probability of the identified confidence set D_hat
          default: 0.95
        optimizer:
          $ref: '#/components/schemas/OptimizerSpecOut'
          description: the optimiser and its settings
        batch_size:
          type: integer
          maximum: 4096
          minimum: 1
          title: Batch Size
          description: demonstrations drawn (without replacement) per iteration
          default: 16
        iterations:
          type: integer
          maximum: 10000
          minimum: 0
          title: Iterations
          description: optimiser steps; 0 evaluates the starting parameters. The result
            is the iterate with the lowest validation loss (training loss without
            validation data)
          default: 200
        seed:
          type: integer
          exclusiveMaximum: 9223372036854775808
          minimum: 0
          title: Seed
          description: 'seeds the validation split and the minibatches: the same spec,
            data and seed give the same result'
          default: 0
        validation_fraction:
          type: number
          exclusiveMaximum: 1.0
          minimum: 0.0
          title: Validation Fraction
          description: the share of the demonstrations held out for validation (rounded;
            at least one is kept for training)
          default: 0.2
        horizon:
          anyOf:
          - type: integer
            maximum: 10000
            minimum: 1
          - type: 'null'
          title: Horizon
          description: 'the finite_horizon layer''s plan length in steps; null: the
            longest demonstration''s length. Other layers ignore it'
        action_delay:
          type: integer
          maximum: 100
          minimum: 0
          title: Action Delay
          description: 'steps the expert acts late: the policy imitates u_(t+k) =
            K x_t (the model is still identified from x_(t+1) = A x_t + B u_t); needs
            the action loss'
          default: 0
        robustness:
          $ref: '#/components/schemas/RobustnessSpecOut'
          description: the set the candidate gains are compared on, the draws, and
            the recommendation's objective
        max_step_retries:
          type: integer
          maximum: 20
          minimum: 0
          title: Max Step Retries
          description: how often a step that makes the layer fail (an infeasible program,
            a non-finite loss) is retaken from the previous parameters with half the
            learning rate before it is skipped
          default: 5
      additionalProperties: false
      type: object
      required:
      - layer
      - learn
      - known
      - init
      - D_structure
      - loss
      - confidence
      - optimizer
      - batch_size
      - iterations
      - seed
      - validation_fraction
      - horizon
      - action_delay
      - robustness
      - max_step_retries
      title: FitSpec
      description: |-
        One imitation-learning fit. Every parameter is known (given, fixed), learned (from `init`
        if given), or neither; a learned one without `init` and one that is neither start from the
        model identified from the demonstrations (A_bar, B_bar, sigma, and D its confidence set at
        `confidence`), Q and R from the identity. Minibatch 16 and 200 iterations as in the paper;
        the optimiser is Adam (lr 0.01) and the loss the action loss, which measured better than the
        paper's RMSprop and trajectory loss on textbook systems (`rlqr experiment systems`).
    FitState:
      type: string
      enum:
      - queued
      - running
      - succeeded
      - failed
      - cancelled
      title: FitState
      description: 'A fit''s state: queued, running (queued again if its worker stops),
        succeeded, failed, cancelled.'
    GroundTruth:
      properties:
        A_bar:
          items:
            items:
              type: number
            type: array
            minItems: 1
          type: array
          minItems: 1
          title: A Bar
          description: the true nominal A, n x n
        B_bar:
          items:
            items:
              type: number
            type: array
            minItems: 1
          type: array
          minItems: 1
          title: B Bar
          description: the true nominal B, n x m
        D:
          items:
            items:
              type: number
            type: array
            minItems: 1
          type: array
          minItems: 1
          title: D
          description: the true uncertainty set, (n + m) x (n + m), positive definite
        sigma:
          type: number
          exclusiveMinimum: 0.0
          title: Sigma
          description: the true noise scale
        Q:
          anyOf:
          - items:
              items:
                type: number
              type: array
              minItems: 1
            type: array
            minItems: 1
          - type: 'null'
          title: Q
          description: the state cost weight (default identity)
        R:
          anyOf:
          - items:
              items:
                type: number
              type: array
              minItems: 1
            type: array
            minItems: 1
          - type: 'null'
          title: R
          description: the action cost weight (default identity)
        K:
          anyOf:
          - items:
              items:
                type: number
              type: array
              minItems: 1
            type: array
            minItems: 1
          - type: 'null'
          title: K
          description: the expert's gain, if known
      additionalProperties: false
      type: object
      required:
      - A_bar
      - B_bar
      - D
      - sigma
      title: GroundTruth
      description: The true uncertain system, for synthetic benchmarks (validation
        cost, model losses).
    IdentificationOut:
      properties:
        A_hat:
          items:
            items:
              type: number
            type: array
          type: array
          title: A Hat
          description: the least-squares A
        B_hat:
          items:
            items:
              type: number
            type: array
          type: array
          title: B Hat
          description: the least-squares B
        sigma_hat:
          type: number
          title: Sigma Hat
          description: the residuals' noise scale
        D_hat:
          items:
            items:
              type: number
            type: array
          type: array
          title: D Hat
          description: the confidence set's matrix, (n + m) x (n + m)
        D_condition:
          anyOf:
          - type: number
          - type: 'null'
          title: D Condition
          description: condition number of D_hat
        confidence:
          type: number
          title: Confidence
          description: the probability of the set
        samples:
          type: integer
          title: Samples
          description: steps x_t -> x_(t+1) used
        rank:
          type: integer
          title: Rank
          description: rank of the regressor [x_t; u_t]; n + m when the data identify
            [A, B]
        identifiable:
          type: boolean
          title: Identifiable
          description: whether rank == n + m
      type: object
      required:
      - A_hat
      - B_hat
      - sigma_hat
      - D_hat
      - D_condition
      - confidence
      - samples
      - rank
      - identifiable
      title: IdentificationOut
      description: |-
        The least-squares model of the training demonstrations and its confidence set: with
        probability `confidence` (under x' = A x + B u + sigma w, w ~ N(0, I)), [A, B] lies in
        {X : (X - [A_hat, B_hat]) D_hat (X - [A_hat, B_hat])^T <= I}.
    LabelsUpdate:
      properties:
        name:
          anyOf:
          - type: string
            maxLength: 200
            minLength: 1
            pattern: ^[^\x00-\x1f\x7f-\x9f\u200b\u202a-\u202e\u2060\u2066-\u2069\ufeff]*$
          - type: 'null'
          title: Name
          description: the new name; null clears it
        tags:
          anyOf:
          - items:
              type: string
              maxLength: 64
              minLength: 1
              pattern: ^[^\x00-\x1f\x7f-\x9f\u200b\u202a-\u202e\u2060\u2066-\u2069\ufeff\s]([^\x00-\x1f\x7f-\x9f\u200b\u202a-\u202e\u2060\u2066-\u2069\ufeff]*[^\x00-\x1f\x7f-\x9f\u200b\u202a-\u202e\u2060\u2066-\u2069\ufeff\s])?$
            type: array
            maxItems: 20
            description: labels to find it by; kept sorted, once each
          - type: 'null'
          title: Tags
          description: the new tags (all of them)
        notes:
          anyOf:
          - type: string
            maxLength: 10000
            pattern: ^[^\x00-\x08\x0b\x0c\x0e-\x1f\x7f-\x9f]*$
          - type: 'null'
          title: Notes
          description: the new notes
      additionalProperties: false
      type: object
      title: LabelsUpdate
      description: 'New labels: the fields given replace the old ones (name null clears
        it), the rest stay.'
    Layer:
      type: string
      enum:
      - robust
      - lmi
      - dare
      - finite_horizon
      title: Layer
      description: robust (LMI-Robust-LQR), lmi (LMI-LQR), dare (exact Riccati LQR),
        finite_horizon (a plan over `horizon` steps, acting by its first gain)
    Loss:
      type: string
      enum:
      - trajectory
      - action
      title: Loss
      description: 'action: behaviour cloning on the demonstrated states; trajectory:
        the paper''s rollouts'
    Metric:
      type: string
      enum:
      - train_loss
      - validation_loss
      - worst_case_cost
      - validation_cost
      - spectral_radius
      - duration_seconds
      title: Metric
      description: a fit's final metric, to sort, filter or choose the best by
    MetricOut:
      properties:
        iteration:
          type: integer
          title: Iteration
          description: '1, 2, ...: the losses after this many optimiser steps'
        train_loss:
          type: number
          title: Train Loss
          description: the spec's loss on the training demonstrations
        validation_loss:
          anyOf:
          - type: number
          - type: 'null'
          title: Validation Loss
          description: the same loss on the held-out demonstrations; null when none
            are held out
        model_losses:
          additionalProperties:
            type: number
          type: object
          title: Model Losses
          description: 'only with ground truth: each learned parameter''s distance
            to the true one (relative Frobenius norm; absolute when the true one is
            zero)'
      type: object
      required:
      - iteration
      - train_loss
      - validation_loss
      - model_losses
      title: MetricOut
    MetricsOut:
      properties:
        fit_id:
          type: string
          title: Fit Id
          description: the fit
        items:
          items:
            $ref: '#/components/schemas/MetricOut'
          type: array
          title: Items
          description: one per iteration, in order
      type: object
      required:
      - fit_id
      - items
      title: MetricsOut
    OptimizerName:
      type: string
      enum:
      - rmsprop
      - adam
      - sgd
      title: OptimizerName
      description: the optimiser
    OptimizerSpec:
      properties:
        name:
          $ref: '#/components/schemas/OptimizerName'
          description: 'the optimiser: adam, rmsprop or sgd'
          default: adam
        lr:
          type: number
          maximum: 10.0
          exclusiveMinimum: 0.0
          title: Lr
          description: the learning rate (a step that fails is retaken with half of
            it)
          default: 0.01
        momentum:
          type: number
          exclusiveMaximum: 1.0
          minimum: 0.0
          title: Momentum
          description: sgd's and rmsprop's momentum; adam ignores it
          default: 0.5
      additionalProperties: false
      type: object
      title: OptimizerSpec
      description: |-
        Adam by default: RMSprop (the paper's) has no bias correction, so its first steps are
        about ten times lr, which threw robust fits that start from an identified model far off.
    OptimizerSpecOut:
      properties:
        name:
          $ref: '#/components/schemas/OptimizerName'
          description: 'the optimiser: adam, rmsprop or sgd'
          default: adam
        lr:
          type: number
          maximum: 10.0
          exclusiveMinimum: 0.0
          title: Lr
          description: the learning rate (a step that fails is retaken with half of
            it)
          default: 0.01
        momentum:
          type: number
          exclusiveMaximum: 1.0
          minimum: 0.0
          title: Momentum
          description: sgd's and rmsprop's momentum; adam ignores it
          default: 0.5
      additionalProperties: false
      type: object
      required:
      - name
      - lr
      - momentum
      title: OptimizerSpecOut
      description: |-
        Adam by default: RMSprop (the paper's) has no bias correction, so its first steps are
        about ten times lr, which threw robust fits that start from an identified model far off.
    Page_BatchOut_:
      properties:
        items:
          items:
            $ref: '#/components/schemas/BatchOut'
          type: array
          title: Items
          description: this page's objects, in the listing's order
        next_page_token:
          anyOf:
          - type: string
          - type: 'null'
          title: Next Page Token
          description: pass as page_token for the next page; null on the last page
      type: object
      required:
      - items
      - next_page_token
      title: Page[BatchOut]
    Page_DatasetOut_:
      properties:
        items:
          items:
            $ref: '#/components/schemas/DatasetOut'
          type: array
          title: Items
          description: this page's objects, in the listing's order
        next_page_token:
          anyOf:
          - type: string
          - type: 'null'
          title: Next Page Token
          description: pass as page_token for the next page; null on the last page
      type: object
      required:
      - items
      - next_page_token
      title: Page[DatasetOut]
    Page_EvaluationOut_:
      properties:
        items:
          items:
            $ref: '#/components/schemas/EvaluationOut'
          type: array
          title: Items
          description: this page's objects, in the listing's order
        next_page_token:
          anyOf:
          - type: string
          - type: 'null'
          title: Next Page Token
          description: pass as page_token for the next page; null on the last page
      type: object
      required:
      - items
      - next_page_token
      title: Page[EvaluationOut]
    Page_FitOut_:
      properties:
        items:
          items:
            $ref: '#/components/schemas/FitOut'
          type: array
          title: Items
          description: this page's objects, in the listing's order
        next_page_token:
          anyOf:
          - type: string
          - type: 'null'
          title: Next Page Token
          description: pass as page_token for the next page; null on the last page
      type: object
      required:
      - items
      - next_page_token
      title: Page[FitOut]
    Page_TrajectoryIn_:
      properties:
        items:
          items:
            $ref: '#/components/schemas/TrajectoryIn'
          type: array
          title: Items
          description: this page's objects, in the listing's order
        next_page_token:
          anyOf:
          - type: string
          - type: 'null'
          title: Next Page Token
          description: pass as page_token for the next page; null on the last page
      type: object
      required:
      - items
      - next_page_token
      title: Page[TrajectoryIn]
    ParameterName:
      type: string
      enum:
      - A_bar
      - B_bar
      - D
      - sigma
      - Q
      - R
      title: ParameterName
      description: 'the parameters of a layer: the nominal model, its uncertainty
        set, costs'
    ParameterValues:
      properties:
        A_bar:
          items:
            items:
              type: number
            type: array
          type: array
          description: the nominal A, n x n
        B_bar:
          items:
            items:
              type: number
            type: array
          type: array
          description: the nominal B, n x m
        D:
          items:
            items:
              type: number
            type: array
          type: array
          description: 'the uncertainty set {[A, B] : ([A, B] - [A_bar, B_bar]) D
            ([A, B] - [A_bar, B_bar])^T <= I}, (n+m) x (n+m), symmetric positive definite'
        sigma:
          type: number
          exclusiveMinimum: 0.0
          description: the noise scale, a number > 0
        Q:
          items:
            items:
              type: number
            type: array
          type: array
          description: the state cost, n x n, symmetric positive definite
        R:
          items:
            items:
              type: number
            type: array
          type: array
          description: the input cost, m x m, symmetric positive definite
      additionalProperties: false
      type: object
      description: A value for some of the parameters, by name (n states, m inputs).
    PlotKind:
      type: string
      enum:
      - losses
      - model_errors
      - response
      - poles
      title: PlotKind
      description: |-
        The plots of a fit: its loss curves, its model errors per iteration (ground truth only),
        its closed-loop responses, its closed-loop poles.
    ProblemDetail:
      description: The body of every error response (RFC 9457).
      properties:
        type:
          description: 'about:blank: the status says what kind of error it is'
          title: Type
          type: string
        title:
          description: the status's short name, or the kind of refusal
          title: Title
          type: string
        status:
          description: the HTTP status
          title: Status
          type: integer
        detail:
          description: what happened
          title: Detail
          type: string
        instance:
          description: the request's path
          title: Instance
          type: string
        errors:
          anyOf:
          - items:
              $ref: '#/components/schemas/FieldError'
            type: array
          - type: 'null'
          default: null
          description: the fields at fault; left out when the error is about no field
          title: Errors
      required:
      - type
      - title
      - status
      - detail
      - instance
      title: ProblemDetail
      type: object
    Progress:
      properties:
        iteration:
          type: integer
          title: Iteration
          description: iterations run
        total:
          type: integer
          title: Total
          description: iterations asked for (spec.iterations)
        phase:
          anyOf:
          - type: string
          - type: 'null'
          title: Phase
          description: 'what a running fit is doing: preparing, training, judging
            candidates (with its step, e.g. ''judging candidates: the certificates
            of 5 gains''); null when it is not running'
      type: object
      required:
      - iteration
      - total
      - phase
      title: Progress
    Ready:
      properties:
        status:
          type: string
          title: Status
          description: ready, or not ready (503)
        checks:
          anyOf:
          - additionalProperties:
              $ref: '#/components/schemas/CheckOut'
            type: object
          - type: 'null'
          title: Checks
          description: 'database, migrations, workers: only for a caller with a valid
            key (null otherwise)'
      type: object
      required:
      - status
      - checks
      title: Ready
    RelativeSet:
      properties:
        kind:
          type: string
          const: relative
          title: Kind
          description: relative
        A:
          type: number
          maximum: 10.0
          minimum: 0.0
          title: A
          description: the relative half-width of each entry of A, e.g. 0.1 for +-10
            %
        B:
          type: number
          maximum: 10.0
          minimum: 0.0
          title: B
          description: the relative half-width of each entry of B, e.g. 0.2 for +-20
            %
      additionalProperties: false
      type: object
      required:
      - kind
      - A
      - B
      title: RelativeSet
      description: |-
        Every entry of A within +-A (a fraction) of the identified A, of B within +-B of the
        identified B. Sampled on that box; certified on an ellipsoid of the D form that contains it.
    RelativeWidthsOut:
      properties:
        A:
          type: number
          title: A
          description: each entry of A within +- this fraction of the identified one
        B:
          type: number
          title: B
          description: each entry of B within +- this fraction of the identified one
      type: object
      required:
      - A
      - B
      title: RelativeWidthsOut
    ResponseSeriesOut:
      properties:
        index:
          type: integer
          title: Index
          description: the state coordinate i of x_0 = e_i (initial_state), or the
            input j of the constant disturbance d = e_j added to u from x_0 = 0 (input_step);
            from 0
        nominal:
          items:
            anyOf:
            - type: number
            - type: 'null'
          type: array
          title: Nominal
          description: '|x_t| (Euclidean norm), t = 0..horizon, on the fit''s model
            (A_bar, B_bar); null where it overflows float64'
        nominal_input:
          items:
            anyOf:
            - type: number
            - type: 'null'
          type: array
          title: Nominal Input
          description: '|u_t|, t = 0..horizon-1, on the fit''s model: |K x_t|, or
            |K x_t + d| for a step'
        p5:
          anyOf:
          - items:
              anyOf:
              - type: number
              - type: 'null'
            type: array
          - type: 'null'
          title: P5
          description: the 5th percentile of |x_t| over the sampled models, per step
            (null without D)
        p50:
          anyOf:
          - items:
              anyOf:
              - type: number
              - type: 'null'
            type: array
          - type: 'null'
          title: P50
          description: the median of |x_t| over the sampled models, per step (null
            without D)
        p95:
          anyOf:
          - items:
              anyOf:
              - type: number
              - type: 'null'
            type: array
          - type: 'null'
          title: P95
          description: the 95th percentile of |x_t| over the sampled models, per step
            (null without D; null entries where models diverge past float64)
      type: object
      required:
      - index
      - nominal
      - nominal_input
      - p5
      - p50
      - p95
      title: ResponseSeriesOut
      description: |-
        One unit experiment of u = K x, run for `horizon` steps without noise: norms per step on
        the fit's model, and their percentiles over the models sampled from the set D.
    ResponsesOut:
      properties:
        initial_state:
          items:
            $ref: '#/components/schemas/ResponseSeriesOut'
          type: array
          title: Initial State
          description: 'one per state coordinate i: the response from x_0 = e_i'
        input_step:
          items:
            $ref: '#/components/schemas/ResponseSeriesOut'
          type: array
          title: Input Step
          description: 'one per input j: the response from x_0 = 0 to u_t = K x_t
            + e_j'
      type: object
      required:
      - initial_state
      - input_step
      title: ResponsesOut
    RobustnessOut:
      properties:
        set:
          $ref: '#/components/schemas/EvaluationSetOut'
          description: the set the candidates are judged on
        samples:
          type: integer
          title: Samples
          description: models drawn from the set, the same for every candidate
        objective:
          type: string
          title: Objective
          description: 'what the recommendation weighed: balanced, imitate or guarantee'
        candidates:
          items:
            $ref: '#/components/schemas/CandidateOut'
          type: array
          title: Candidates
          description: one per gain
        recommended:
          type: string
          title: Recommended
          description: the name of the candidate to deploy
        recommendation_reason:
          type: string
          title: Recommendation Reason
          description: why, in words
        left_out:
          items:
            type: string
          type: array
          title: Left Out
          description: 'candidates left out of the recommendation: made from a model
            the data checks found biased'
        largest_certifiable_radius:
          anyOf:
          - type: number
          - type: 'null'
          title: Largest Certifiable Radius
          description: 'when no gain is certifiable on the whole set: the largest
            fraction of its radius on which the set_robust gain is; null otherwise'
        largest_certifiable_confidence:
          anyOf:
          - type: number
          - type: 'null'
          title: Largest Certifiable Confidence
          description: the same as a confidence, for a confidence set; null otherwise
      type: object
      required:
      - set
      - samples
      - objective
      - candidates
      - recommended
      - recommendation_reason
      - left_out
      - largest_certifiable_radius
      - largest_certifiable_confidence
      title: RobustnessOut
      description: |-
        Every candidate gain on one set and one sample of it, and the one to deploy (the rule is in
        docs/fitting.md, "Which gain to deploy").
    RobustnessSpec:
      properties:
        set:
          oneOf:
          - $ref: '#/components/schemas/ConfidenceSet'
          - $ref: '#/components/schemas/RelativeSet'
          - $ref: '#/components/schemas/EllipsoidSet'
          title: Set
          description: 'the set the certificates and sampled figures are over: confidence
            (default: the data''s confidence set), relative (entrywise +- fractions
            of the identified model) or ellipsoid (given A_bar, B_bar, D)'
          discriminator:
            propertyName: kind
            mapping:
              confidence: '#/components/schemas/ConfidenceSet-Input'
              ellipsoid: '#/components/schemas/EllipsoidSet'
              relative: '#/components/schemas/RelativeSet'
        samples:
          type: integer
          maximum: 5000
          minimum: 1
          title: Samples
          description: models drawn from the set (the same draws for every candidate)
          default: 200
        objective:
          type: string
          enum:
          - balanced
          - imitate
          - guarantee
          title: Objective
          description: 'what the recommendation weighs: balanced (stable on every
            draw, then the held-out action error, ties to the certificate), imitate
            (the held-out action error alone) or guarantee (the lowest certified cost
            among certified gains)'
          default: balanced
      additionalProperties: false
      type: object
      title: RobustnessSpec
      description: |-
        Where the fit's gain and the other candidates are compared (docs/fitting.md), and what
        the recommendation weighs.
    RobustnessSpecOut:
      properties:
        set:
          oneOf:
          - $ref: '#/components/schemas/ConfidenceSetOut'
          - $ref: '#/components/schemas/RelativeSet'
          - $ref: '#/components/schemas/EllipsoidSet'
          title: Set
          description: 'the set the certificates and sampled figures are over: confidence
            (default: the data''s confidence set), relative (entrywise +- fractions
            of the identified model) or ellipsoid (given A_bar, B_bar, D)'
          discriminator:
            propertyName: kind
            mapping:
              confidence: '#/components/schemas/ConfidenceSet-Output'
              ellipsoid: '#/components/schemas/EllipsoidSet'
              relative: '#/components/schemas/RelativeSet'
        samples:
          type: integer
          maximum: 5000
          minimum: 1
          title: Samples
          description: models drawn from the set (the same draws for every candidate)
          default: 200
        objective:
          type: string
          enum:
          - balanced
          - imitate
          - guarantee
          title: Objective
          description: 'what the recommendation weighs: balanced (stable on every
            draw, then the held-out action error, ties to the certificate), imitate
            (the held-out action error alone) or guarantee (the lowest certified cost
            among certified gains)'
          default: balanced
      additionalProperties: false
      type: object
      required:
      - set
      - samples
      - objective
      title: RobustnessSpecOut
      description: |-
        Where the fit's gain and the other candidates are compared (docs/fitting.md), and what
        the recommendation weighs.
    SaturationCheckOut:
      properties:
        found:
          type: boolean
          title: Found
          description: whether the check found the defect
        message:
          type: string
          title: Message
          description: what it found, or why not, with the figures
        conclusive:
          anyOf:
          - type: boolean
          - type: 'null'
          title: Conclusive
          description: 'whether the data sufficed for a verdict (null: always)'
        censored_fraction:
          type: number
          title: Censored Fraction
          description: the share of the steps left out of imitation
      type: object
      required:
      - found
      - message
      - conclusive
      - censored_fraction
      title: SaturationCheckOut
    SpreadOut:
      properties:
        samples:
          type: integer
          title: Samples
          description: models drawn
        seed:
          type: integer
          title: Seed
          description: 'the seed of the draws: the same models on every call'
        fraction_stable:
          type: number
          title: Fraction Stable
          description: share of the models whose closed loop A + B K is stable
        spectral_radius_min:
          type: number
          title: Spectral Radius Min
          description: smallest spectral radius of A + B K over the models
        spectral_radius_median:
          type: number
          title: Spectral Radius Median
          description: median spectral radius (the lower middle value for an even
            count)
        spectral_radius_max:
          type: number
          title: Spectral Radius Max
          description: largest spectral radius of A + B K over the models
      type: object
      required:
      - samples
      - seed
      - fraction_stable
      - spectral_radius_min
      - spectral_radius_median
      - spectral_radius_max
      title: SpreadOut
      description: |-
        The gain on models drawn from the fit's set {[A, B] : (X^T - mu^T)^T D (X^T - mu^T) <= I},
        mu = [A_bar, B_bar] (robustlqr.assessment.sample_models, interior draws, a fixed seed).
    StateCounts:
      properties:
        queued:
          type: integer
          title: Queued
          description: fits waiting for a worker
        running:
          type: integer
          title: Running
          description: fits a worker is running
        succeeded:
          type: integer
          title: Succeeded
          description: fits with a controller
        failed:
          type: integer
          title: Failed
          description: fits that ended with an error
        cancelled:
          type: integer
          title: Cancelled
          description: fits cancelled (a running one keeps a partial controller)
      type: object
      required:
      - queued
      - running
      - succeeded
      - failed
      - cancelled
      title: StateCounts
      description: How many of the batch's fits are in each state.
    SummaryFormat:
      type: string
      enum:
      - json
      - csv
      title: SummaryFormat
    SummaryRow:
      properties:
        fit_id:
          type: string
          title: Fit Id
          description: the fit
        name:
          anyOf:
          - type: string
          - type: 'null'
          title: Name
          description: its label
        state:
          $ref: '#/components/schemas/FitState'
          description: its state
        values:
          additionalProperties: true
          type: object
          title: Values
          description: this fit's value of each swept field
        K:
          anyOf:
          - items:
              items:
                type: number
              type: array
            type: array
          - type: 'null'
          title: K
          description: the gain (null until the fit has a controller)
        train_loss:
          anyOf:
          - type: number
          - type: 'null'
          title: Train Loss
          description: the training loss at the last iteration recorded
        validation_loss:
          anyOf:
          - type: number
          - type: 'null'
          title: Validation Loss
          description: the validation loss at the last iteration recorded
        worst_case_cost:
          anyOf:
          - type: number
          - type: 'null'
          title: Worst Case Cost
          description: the controller's (see ControllerOut)
        validation_cost:
          anyOf:
          - type: number
          - type: 'null'
          title: Validation Cost
          description: the controller's (see ControllerOut)
        spectral_radius:
          anyOf:
          - type: number
          - type: 'null'
          title: Spectral Radius
          description: the controller's (see ControllerOut)
        duration_seconds:
          anyOf:
          - type: number
          - type: 'null'
          title: Duration Seconds
          description: how long it ran, once finished
        iterations:
          type: integer
          title: Iterations
          description: iterations run
      type: object
      required:
      - fit_id
      - name
      - state
      - values
      - K
      - train_loss
      - validation_loss
      - worst_case_cost
      - validation_cost
      - spectral_radius
      - duration_seconds
      - iterations
      title: SummaryRow
    Sweep:
      properties:
        layer:
          anyOf:
          - items:
              $ref: '#/components/schemas/Layer'
            type: array
            minItems: 1
          - type: 'null'
          title: Layer
          description: values of layer to try
        learn:
          anyOf:
          - items:
              anyOf:
              - items:
                  $ref: '#/components/schemas/ParameterName'
                type: array
              - type: 'null'
            type: array
            minItems: 1
          - type: 'null'
          title: Learn
          description: values of learn to try
        known:
          anyOf:
          - items:
              $ref: '#/components/schemas/ParameterValues'
            type: array
            minItems: 1
          - type: 'null'
          title: Known
          description: values of known to try
        init:
          anyOf:
          - items:
              $ref: '#/components/schemas/ParameterValues'
            type: array
            minItems: 1
          - type: 'null'
          title: Init
          description: values of init to try
        D_structure:
          anyOf:
          - items:
              $ref: '#/components/schemas/DStructure'
            type: array
            minItems: 1
          - type: 'null'
          title: D Structure
          description: values of D_structure to try
        loss:
          anyOf:
          - items:
              $ref: '#/components/schemas/Loss'
            type: array
            minItems: 1
          - type: 'null'
          title: Loss
          description: values of loss to try
        confidence:
          anyOf:
          - items:
              type: number
            type: array
            minItems: 1
          - type: 'null'
          title: Confidence
          description: values of confidence to try
        optimizer:
          anyOf:
          - items:
              $ref: '#/components/schemas/OptimizerSpec'
            type: array
            minItems: 1
          - type: 'null'
          title: Optimizer
          description: values of optimizer to try
        batch_size:
          anyOf:
          - items:
              type: integer
            type: array
            minItems: 1
          - type: 'null'
          title: Batch Size
          description: values of batch_size to try
        iterations:
          anyOf:
          - items:
              type: integer
            type: array
            minItems: 1
          - type: 'null'
          title: Iterations
          description: values of iterations to try
        seed:
          anyOf:
          - items:
              type: integer
            type: array
            minItems: 1
          - type: 'null'
          title: Seed
          description: values of seed to try
        validation_fraction:
          anyOf:
          - items:
              type: number
            type: array
            minItems: 1
          - type: 'null'
          title: Validation Fraction
          description: values of validation_fraction to try
        horizon:
          anyOf:
          - items:
              anyOf:
              - type: integer
                maximum: 10000
                minimum: 1
              - type: 'null'
            type: array
            minItems: 1
          - type: 'null'
          title: Horizon
          description: values of horizon to try
        action_delay:
          anyOf:
          - items:
              type: integer
            type: array
            minItems: 1
          - type: 'null'
          title: Action Delay
          description: values of action_delay to try
        robustness:
          anyOf:
          - items:
              $ref: '#/components/schemas/RobustnessSpec'
            type: array
            minItems: 1
          - type: 'null'
          title: Robustness
          description: values of robustness to try
        max_step_retries:
          anyOf:
          - items:
              type: integer
            type: array
            minItems: 1
          - type: 'null'
          title: Max Step Retries
          description: values of max_step_retries to try
        dataset_id:
          anyOf:
          - items:
              anyOf:
              - type: string
                maxLength: 100
                pattern: ^[^\x00]*$
              - type: 'null'
            type: array
            minItems: 1
          - type: 'null'
          title: Dataset Id
          description: values of dataset_id to try
        priority:
          anyOf:
          - items:
              type: integer
            type: array
            minItems: 1
          - type: 'null'
          title: Priority
          description: values of priority to try
      additionalProperties: false
      type: object
      title: Sweep
      description: Each field a list of values; the batch has one fit per combination,
        in field order.
    TrajectoryIn:
      properties:
        states:
          items:
            items:
              type: number
            type: array
            minItems: 1
          type: array
          minItems: 2
          title: States
          description: x_0..x_T, (T+1) rows of n numbers
        actions:
          items:
            items:
              type: number
            type: array
            minItems: 1
          type: array
          minItems: 1
          title: Actions
          description: u_0..u_(T-1), T rows of m numbers
      additionalProperties: false
      type: object
      required:
      - states
      - actions
      title: TrajectoryIn
    WarningOut:
      properties:
        code:
          type: string
          title: Code
          description: a stable code (docs/fitting.md lists them)
        message:
          type: string
          title: Message
          description: what happened, with the figures, in words
      type: object
      required:
      - code
      - message
      title: WarningOut
  securitySchemes:
    HTTPBearer:
      type: http
      scheme: bearer
  headers:
    X-Request-ID:
      description: The request's id (the client's X-Request-ID if it sent one of 1
        to 64 characters A-Z a-z 0-9 . _ -, else a new one), as the service's log
        lines name it
      schema:
        type: string
    Retry-After:
      description: Seconds to wait before retrying
      schema:
        type: integer
        minimum: 1
    Location:
      description: The path of what the request created
      schema:
        type: string
    WWW-Authenticate:
      description: Bearer
      schema:
        type: string
    Allow:
      description: The methods the path has
      schema:
        type: string
    Content-Disposition:
      description: 'attachment; filename=...: sent with a file (format=npz, mat or
        csv)'
      schema:
        type: string
  responses:
    BadRequest:
      description: The body could not be parsed
      headers:
        X-Request-ID:
          $ref: '#/components/headers/X-Request-ID'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/ProblemDetail'
    Unauthorized:
      description: No key, or a key that is not valid
      headers:
        X-Request-ID:
          $ref: '#/components/headers/X-Request-ID'
        WWW-Authenticate:
          $ref: '#/components/headers/WWW-Authenticate'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/ProblemDetail'
    NotFound:
      description: No such object for this tenant
      headers:
        X-Request-ID:
          $ref: '#/components/headers/X-Request-ID'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/ProblemDetail'
    MethodNotAllowed:
      description: The path has no such method; Allow lists those it has
      headers:
        X-Request-ID:
          $ref: '#/components/headers/X-Request-ID'
        Allow:
          $ref: '#/components/headers/Allow'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/ProblemDetail'
    Conflict:
      description: The object is not in a state that allows this
      headers:
        X-Request-ID:
          $ref: '#/components/headers/X-Request-ID'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/ProblemDetail'
    PayloadTooLarge:
      description: The body is larger than the limit
      headers:
        X-Request-ID:
          $ref: '#/components/headers/X-Request-ID'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/ProblemDetail'
    UnsupportedMediaType:
      description: The body is not application/json
      headers:
        X-Request-ID:
          $ref: '#/components/headers/X-Request-ID'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/ProblemDetail'
    InvalidRequest:
      description: The request is not valid (a body field, a path or query value,
        an unknown or repeated query parameter); `errors` names the fields
      headers:
        X-Request-ID:
          $ref: '#/components/headers/X-Request-ID'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/ProblemDetail'
    TooManyRequests:
      description: Too many requests for this tenant; see Retry-After
      headers:
        X-Request-ID:
          $ref: '#/components/headers/X-Request-ID'
        Retry-After:
          $ref: '#/components/headers/Retry-After'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/ProblemDetail'
    ServiceUnavailable:
      description: The database is busy or unavailable; see Retry-After
      headers:
        X-Request-ID:
          $ref: '#/components/headers/X-Request-ID'
        Retry-After:
          $ref: '#/components/headers/Retry-After'
      content:
        application/problem+json:
          schema:
            $ref: '#/components/schemas/ProblemDetail'
