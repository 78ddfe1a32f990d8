openapi: 3.1.0
info:
  title: rlqr
  description: Learn robust linear controllers from demonstrations.
  version: 0.1.0
paths:
  /v1/datasets:
    post:
      tags:
      - datasets
      summary: Create Dataset
      operationId: create_dataset_v1_datasets_post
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
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/DatasetOut'
        '400':
          description: The body could not be parsed
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          description: No key, or a key that is not valid
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '404':
          description: No such object for this tenant
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '409':
          description: The object is not in a state that allows this
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '413':
          description: The body is larger than the limit
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '415':
          description: The body is not application/json
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          description: The request is not valid; `errors` names the fields
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '429':
          description: Too many requests or queued fits for this tenant; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '503':
          description: The database is busy or unavailable; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
    get:
      tags:
      - datasets
      summary: List Datasets
      operationId: list_datasets_v1_datasets_get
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
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Page_DatasetOut_'
        '400':
          description: The body could not be parsed
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          description: No key, or a key that is not valid
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '404':
          description: No such object for this tenant
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '409':
          description: The object is not in a state that allows this
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '413':
          description: The body is larger than the limit
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '415':
          description: The body is not application/json
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          description: The request is not valid; `errors` names the fields
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '429':
          description: Too many requests or queued fits for this tenant; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '503':
          description: The database is busy or unavailable; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
  /v1/datasets/upload:
    post:
      tags:
      - datasets
      summary: Upload Dataset
      description: 'A dataset from a NumPy .npz or a CSV file (multipart form: name,
        file).'
      operationId: upload_dataset_v1_datasets_upload_post
      requestBody:
        content:
          multipart/form-data:
            schema:
              $ref: '#/components/schemas/Body_upload_dataset_v1_datasets_upload_post'
        required: true
      responses:
        '201':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/DatasetOut'
        '400':
          description: The body could not be parsed
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          description: No key, or a key that is not valid
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '404':
          description: No such object for this tenant
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '409':
          description: The object is not in a state that allows this
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '413':
          description: The body is larger than the limit
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '415':
          description: The body is not application/json
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          description: The request is not valid; `errors` names the fields
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '429':
          description: Too many requests or queued fits for this tenant; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '503':
          description: The database is busy or unavailable; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
      security:
      - HTTPBearer: []
  /v1/datasets/{dataset_id}:
    get:
      tags:
      - datasets
      summary: Get Dataset
      operationId: get_dataset_v1_datasets__dataset_id__get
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
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/DatasetOut'
        '400':
          description: The body could not be parsed
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          description: No key, or a key that is not valid
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '404':
          description: No such object for this tenant
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '409':
          description: The object is not in a state that allows this
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '413':
          description: The body is larger than the limit
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '415':
          description: The body is not application/json
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          description: The request is not valid; `errors` names the fields
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '429':
          description: Too many requests or queued fits for this tenant; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '503':
          description: The database is busy or unavailable; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
    delete:
      tags:
      - datasets
      summary: Delete Dataset
      description: 'Deletes the dataset, its trajectories and its finished fits with
        their controllers. Refused

        (409) while a fit on it is queued or running: cancel those first.'
      operationId: delete_dataset_v1_datasets__dataset_id__delete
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
          description: Successful Response
        '400':
          description: The body could not be parsed
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          description: No key, or a key that is not valid
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '404':
          description: No such object for this tenant
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '409':
          description: The object is not in a state that allows this
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '413':
          description: The body is larger than the limit
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '415':
          description: The body is not application/json
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          description: The request is not valid; `errors` names the fields
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '429':
          description: Too many requests or queued fits for this tenant; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '503':
          description: The database is busy or unavailable; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
  /v1/datasets/{dataset_id}/trajectories:
    get:
      tags:
      - datasets
      summary: List Trajectories
      operationId: list_trajectories_v1_datasets__dataset_id__trajectories_get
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
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Page_TrajectoryIn_'
        '400':
          description: The body could not be parsed
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          description: No key, or a key that is not valid
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '404':
          description: No such object for this tenant
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '409':
          description: The object is not in a state that allows this
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '413':
          description: The body is larger than the limit
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '415':
          description: The body is not application/json
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          description: The request is not valid; `errors` names the fields
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '429':
          description: Too many requests or queued fits for this tenant; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '503':
          description: The database is busy or unavailable; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
  /v1/fits:
    post:
      tags:
      - fits
      summary: Create Fit
      operationId: create_fit_v1_fits_post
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
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/FitOut'
        '400':
          description: The body could not be parsed
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          description: No key, or a key that is not valid
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '404':
          description: No such object for this tenant
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '409':
          description: The object is not in a state that allows this
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '413':
          description: The body is larger than the limit
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '415':
          description: The body is not application/json
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          description: The request is not valid; `errors` names the fields
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '429':
          description: Too many requests or queued fits for this tenant; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '503':
          description: The database is busy or unavailable; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
    get:
      tags:
      - fits
      summary: List Fits
      operationId: list_fits_v1_fits_get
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
          - enum:
            - robust
            - lmi
            - dare
            - finite_horizon
            type: string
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
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/Page_FitOut_'
        '400':
          description: The body could not be parsed
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          description: No key, or a key that is not valid
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '404':
          description: No such object for this tenant
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '409':
          description: The object is not in a state that allows this
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '413':
          description: The body is larger than the limit
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '415':
          description: The body is not application/json
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          description: The request is not valid; `errors` names the fields
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '429':
          description: Too many requests or queued fits for this tenant; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '503':
          description: The database is busy or unavailable; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
  /v1/fits/{fit_id}:
    get:
      tags:
      - fits
      summary: Get Fit
      operationId: get_fit_v1_fits__fit_id__get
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
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/FitOut'
        '400':
          description: The body could not be parsed
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          description: No key, or a key that is not valid
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '404':
          description: No such object for this tenant
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '409':
          description: The object is not in a state that allows this
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '413':
          description: The body is larger than the limit
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '415':
          description: The body is not application/json
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          description: The request is not valid; `errors` names the fields
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '429':
          description: Too many requests or queued fits for this tenant; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '503':
          description: The database is busy or unavailable; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
    delete:
      tags:
      - fits
      summary: Delete Fit
      description: 'Deletes the fit with its controller and metrics. Refused (409)
        while it runs: cancel it

        first.'
      operationId: delete_fit_v1_fits__fit_id__delete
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
          description: Successful Response
        '400':
          description: The body could not be parsed
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          description: No key, or a key that is not valid
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '404':
          description: No such object for this tenant
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '409':
          description: The object is not in a state that allows this
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '413':
          description: The body is larger than the limit
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '415':
          description: The body is not application/json
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          description: The request is not valid; `errors` names the fields
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '429':
          description: Too many requests or queued fits for this tenant; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '503':
          description: The database is busy or unavailable; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
  /v1/fits/{fit_id}/cancel:
    post:
      tags:
      - fits
      summary: Cancel Fit
      description: A queued fit is cancelled at once; a running one stops within one
        iteration.
      operationId: cancel_fit_v1_fits__fit_id__cancel_post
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
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/FitOut'
        '400':
          description: The body could not be parsed
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          description: No key, or a key that is not valid
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '404':
          description: No such object for this tenant
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '409':
          description: The object is not in a state that allows this
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '413':
          description: The body is larger than the limit
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '415':
          description: The body is not application/json
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          description: The request is not valid; `errors` names the fields
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '429':
          description: Too many requests or queued fits for this tenant; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '503':
          description: The database is busy or unavailable; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
  /v1/fits/{fit_id}/controller:
    get:
      tags:
      - fits
      summary: Get Controller
      operationId: get_controller_v1_fits__fit_id__controller_get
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
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/ControllerOut'
        '400':
          description: The body could not be parsed
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          description: No key, or a key that is not valid
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '404':
          description: No such object for this tenant
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '409':
          description: The object is not in a state that allows this
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '413':
          description: The body is larger than the limit
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '415':
          description: The body is not application/json
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          description: The request is not valid; `errors` names the fields
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '429':
          description: Too many requests or queued fits for this tenant; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '503':
          description: The database is busy or unavailable; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
  /v1/fits/{fit_id}/metrics:
    get:
      tags:
      - fits
      summary: Get Metrics
      operationId: get_metrics_v1_fits__fit_id__metrics_get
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
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/MetricsOut'
        '400':
          description: The body could not be parsed
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          description: No key, or a key that is not valid
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '404':
          description: No such object for this tenant
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '409':
          description: The object is not in a state that allows this
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '413':
          description: The body is larger than the limit
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '415':
          description: The body is not application/json
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          description: The request is not valid; `errors` names the fields
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '429':
          description: Too many requests or queued fits for this tenant; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '503':
          description: The database is busy or unavailable; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
  /v1/fits/{fit_id}/events:
    get:
      tags:
      - fits
      summary: Fit Events
      description: 'Server-sent events: `progress` (state, iteration and the new losses)
        as the fit runs,

        then one `end` event with the final state. If the key that opened the stream
        is revoked

        while it is open, the stream ends within half a second with one `revoked`
        event instead,

        `{"error": "the API key was revoked"}`, and nothing more of the fit.'
      operationId: fit_events_v1_fits__fit_id__events_get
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
          description: Successful Response
          content:
            text/event-stream: {}
        '400':
          description: The body could not be parsed
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          description: No key, or a key that is not valid
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '404':
          description: No such object for this tenant
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '409':
          description: The object is not in a state that allows this
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '413':
          description: The body is larger than the limit
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '415':
          description: The body is not application/json
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          description: The request is not valid; `errors` names the fields
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '429':
          description: Too many requests or queued fits for this tenant; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '503':
          description: The database is busy or unavailable; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
  /v1/fits/{fit_id}/plot.png:
    get:
      tags:
      - fits
      summary: Fit Plot
      description: 'The loss curves so far: training and validation imitation loss
        per iteration.'
      operationId: fit_plot_v1_fits__fit_id__plot_png_get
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
          description: Successful Response
          content:
            image/png: {}
        '400':
          description: The body could not be parsed
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          description: No key, or a key that is not valid
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '404':
          description: No such object for this tenant
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '409':
          description: The object is not in a state that allows this
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '413':
          description: The body is larger than the limit
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '415':
          description: The body is not application/json
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          description: The request is not valid; `errors` names the fields
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '429':
          description: Too many requests or queued fits for this tenant; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '503':
          description: The database is busy or unavailable; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
  /v1/batches:
    post:
      tags:
      - batches
      summary: Create Batch
      operationId: create_batch_v1_batches_post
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
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/BatchCreated'
        '400':
          description: The body could not be parsed
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          description: No key, or a key that is not valid
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '404':
          description: No such object for this tenant
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '409':
          description: The object is not in a state that allows this
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '413':
          description: The body is larger than the limit
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '415':
          description: The body is not application/json
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          description: The request is not valid; `errors` names the fields
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '429':
          description: Too many requests or queued fits for this tenant; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '503':
          description: The database is busy or unavailable; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
  /v1/batches/{batch_id}:
    get:
      tags:
      - batches
      summary: Get Batch
      operationId: get_batch_v1_batches__batch_id__get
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
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/BatchOut'
        '400':
          description: The body could not be parsed
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          description: No key, or a key that is not valid
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '404':
          description: No such object for this tenant
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '409':
          description: The object is not in a state that allows this
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '413':
          description: The body is larger than the limit
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '415':
          description: The body is not application/json
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          description: The request is not valid; `errors` names the fields
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '429':
          description: Too many requests or queued fits for this tenant; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '503':
          description: The database is busy or unavailable; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
  /v1/batches/{batch_id}/cancel:
    post:
      tags:
      - batches
      summary: Cancel Batch
      description: Queued fits are cancelled at once, running ones stop within one
        iteration.
      operationId: cancel_batch_v1_batches__batch_id__cancel_post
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
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/BatchOut'
        '400':
          description: The body could not be parsed
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          description: No key, or a key that is not valid
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '404':
          description: No such object for this tenant
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '409':
          description: The object is not in a state that allows this
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '413':
          description: The body is larger than the limit
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '415':
          description: The body is not application/json
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          description: The request is not valid; `errors` names the fields
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '429':
          description: Too many requests or queued fits for this tenant; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '503':
          description: The database is busy or unavailable; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
  /v1/evaluations:
    post:
      tags:
      - evaluations
      summary: Create Evaluation
      description: 'The gain''s spectral radius and stationary cost on the model,
        and with D its certified

        worst-case bound over the set. 503 with Retry-After while this API process
        has as many

        evaluations queued or running as it takes.'
      operationId: create_evaluation_v1_evaluations_post
      requestBody:
        content:
          application/json:
            schema:
              $ref: '#/components/schemas/EvaluationCreate'
        required: true
      responses:
        '200':
          description: Successful Response
          content:
            application/json:
              schema:
                $ref: '#/components/schemas/EvaluationOut'
        '400':
          description: The body could not be parsed
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '401':
          description: No key, or a key that is not valid
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '404':
          description: No such object for this tenant
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '409':
          description: The object is not in a state that allows this
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '413':
          description: The body is larger than the limit
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '415':
          description: The body is not application/json
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '422':
          description: The request is not valid; `errors` names the fields
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '429':
          description: Too many requests or queued fits for this tenant; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
        '503':
          description: The database is busy or unavailable; see Retry-After
          content:
            application/problem+json:
              schema:
                $ref: '#/components/schemas/ProblemDetail'
      security:
      - HTTPBearer: []
components:
  schemas:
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
        fits:
          anyOf:
          - items:
              $ref: '#/components/schemas/FitCreate'
            type: array
            minItems: 1
          - type: 'null'
          title: Fits
        spec:
          anyOf:
          - $ref: '#/components/schemas/FitCreate'
          - type: 'null'
        sweep:
          anyOf:
          - additionalProperties:
              items: {}
              type: array
              minItems: 1
            type: object
          - type: 'null'
          title: Sweep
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
        fit_ids:
          items:
            type: string
          type: array
          title: Fit Ids
      type: object
      required:
      - id
      - fit_ids
      title: BatchCreated
    BatchOut:
      properties:
        id:
          type: string
          title: Id
        created_at:
          type: string
          format: date-time
          title: Created At
        counts:
          additionalProperties:
            type: integer
          type: object
          title: Counts
        fits:
          items:
            $ref: '#/components/schemas/FitOut'
          type: array
          title: Fits
      type: object
      required:
      - id
      - created_at
      - counts
      - fits
      title: BatchOut
    Body_upload_dataset_v1_datasets_upload_post:
      properties:
        name:
          type: string
          maxLength: 200
          minLength: 1
          pattern: ^[^\x00]*$
          title: Name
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
      title: Body_upload_dataset_v1_datasets_upload_post
    ControllerOut:
      properties:
        fit_id:
          type: string
          title: Fit Id
        layer:
          type: string
          title: Layer
        K:
          items:
            items:
              type: number
            type: array
          type: array
          title: K
        A_bar:
          items:
            items:
              type: number
            type: array
          type: array
          title: A Bar
        B_bar:
          items:
            items:
              type: number
            type: array
          type: array
          title: B Bar
        D:
          anyOf:
          - items:
              items:
                type: number
              type: array
            type: array
          - type: 'null'
          title: D
        sigma:
          anyOf:
          - type: number
          - type: 'null'
          title: Sigma
        Q:
          items:
            items:
              type: number
            type: array
          type: array
          title: Q
        R:
          items:
            items:
              type: number
            type: array
          type: array
          title: R
        worst_case_cost:
          anyOf:
          - type: number
          - type: 'null'
          title: Worst Case Cost
        spectral_radius:
          type: number
          title: Spectral Radius
        validation_cost:
          anyOf:
          - type: number
          - type: 'null'
          title: Validation Cost
        warnings:
          items:
            type: string
          type: array
          title: Warnings
          description: 'what to know about the gain: worse than both baselines, destabilising
            the identified model, never moved, data that do not identify [A, B], a
            confidence set shrunk to be solvable'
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
        identification:
          anyOf:
          - $ref: '#/components/schemas/IdentificationOut'
          - type: 'null'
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
      type: object
      required:
      - fit_id
      - layer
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
      - action_error
      - action_error_on
      - baselines
      - identification
      - uncertainty_radius
      - relative_uncertainty_radius
      - D_shrink_factor
      - started_from
      title: ControllerOut
    DatasetCreate:
      properties:
        name:
          type: string
          maxLength: 200
          minLength: 1
          pattern: ^[^\x00]*$
          title: Name
        trajectories:
          items:
            $ref: '#/components/schemas/TrajectoryIn'
          type: array
          minItems: 1
          title: Trajectories
        ground_truth:
          anyOf:
          - $ref: '#/components/schemas/GroundTruth'
          - type: 'null'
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
        name:
          type: string
          title: Name
        n:
          type: integer
          title: N
        m:
          type: integer
          title: M
        trajectory_count:
          type: integer
          title: Trajectory Count
        lengths:
          items:
            type: integer
          type: array
          title: Lengths
        has_ground_truth:
          type: boolean
          title: Has Ground Truth
        created_at:
          type: string
          format: date-time
          title: Created At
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
    EvaluationCreate:
      properties:
        K:
          items:
            items:
              type: number
            type: array
            minItems: 1
          type: array
          minItems: 1
          title: K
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
        sigma:
          type: number
          exclusiveMinimum: 0.0
          title: Sigma
          default: 1.0
      additionalProperties: false
      type: object
      required:
      - K
      title: EvaluationCreate
      description: 'A gain and a system: one model [A, B], or a nominal model with
        its uncertainty D.'
    EvaluationOut:
      properties:
        spectral_radius:
          type: number
          title: Spectral Radius
        stable:
          type: boolean
          title: Stable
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
      type: object
      required:
      - spectral_radius
      - stable
      - stationary_cost
      title: EvaluationOut
    FieldError:
      properties:
        field:
          type: string
          title: Field
        message:
          type: string
          title: Message
      type: object
      required:
      - field
      - message
      title: FieldError
    FitCreate:
      properties:
        layer:
          type: string
          enum:
          - robust
          - lmi
          - dare
          - finite_horizon
          title: Layer
          description: robust (LMI-Robust-LQR), lmi (LMI-LQR), dare (exact Riccati
            LQR), finite_horizon
          default: robust
        learn:
          anyOf:
          - items:
              type: string
              enum:
              - A_bar
              - B_bar
              - D
              - sigma
              - Q
              - R
            type: array
          - type: 'null'
          title: Learn
          description: 'the learned parameters; default: A_bar, B_bar (and D for the
            robust layer), less the known ones'
        known:
          additionalProperties:
            anyOf:
            - items:
                items:
                  type: number
                type: array
              type: array
            - type: number
          propertyNames:
            enum:
            - A_bar
            - B_bar
            - D
            - sigma
            - Q
            - R
          type: object
          title: Known
          description: fixed values; a parameter neither known nor learned is identified
            from the data (A_bar, B_bar, sigma, D) or the identity (Q, R)
        init:
          additionalProperties:
            anyOf:
            - items:
                items:
                  type: number
                type: array
              type: array
            - type: number
          propertyNames:
            enum:
            - A_bar
            - B_bar
            - D
            - sigma
            - Q
            - R
          type: object
          title: Init
          description: 'initial values of learned parameters; default: the identified
            model and confidence set'
        D_structure:
          type: string
          enum:
          - diagonal
          - full
          title: D Structure
          description: 'a learned D: full (Cholesky) or diagonal'
          default: full
        loss:
          type: string
          enum:
          - trajectory
          - action
          title: Loss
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
        batch_size:
          type: integer
          maximum: 4096.0
          minimum: 1.0
          title: Batch Size
          default: 16
        iterations:
          type: integer
          maximum: 10000.0
          minimum: 0.0
          title: Iterations
          default: 200
        seed:
          type: integer
          exclusiveMaximum: 9.223372036854776e+18
          minimum: 0.0
          title: Seed
          default: 0
        validation_fraction:
          type: number
          exclusiveMaximum: 1.0
          minimum: 0.0
          title: Validation Fraction
          default: 0.2
        horizon:
          anyOf:
          - type: integer
            maximum: 10000.0
            minimum: 1.0
          - type: 'null'
          title: Horizon
        max_step_retries:
          type: integer
          maximum: 20.0
          minimum: 0.0
          title: Max Step Retries
          default: 5
        dataset_id:
          anyOf:
          - type: string
            maxLength: 100
            pattern: ^[^\x00]*$
          - type: 'null'
          title: Dataset Id
        trajectories:
          anyOf:
          - items:
              $ref: '#/components/schemas/TrajectoryIn'
            type: array
            minItems: 1
          - type: 'null'
          title: Trajectories
        priority:
          type: integer
          maximum: 100.0
          minimum: -100.0
          title: Priority
          default: 0
      additionalProperties: false
      type: object
      title: FitCreate
      description: 'A fit spec plus where its data is: a stored dataset, or trajectories
        inline.'
    FitOut:
      properties:
        id:
          type: string
          title: Id
        state:
          $ref: '#/components/schemas/FitState'
        layer:
          type: string
          title: Layer
        dataset_id:
          type: string
          title: Dataset Id
        batch_id:
          anyOf:
          - type: string
          - type: 'null'
          title: Batch Id
        progress:
          $ref: '#/components/schemas/Progress'
        attempts:
          type: integer
          title: Attempts
        max_attempts:
          type: integer
          title: Max Attempts
        error:
          anyOf:
          - type: string
          - type: 'null'
          title: Error
        spec:
          additionalProperties: true
          type: object
          title: Spec
        created_at:
          type: string
          format: date-time
          title: Created At
        started_at:
          anyOf:
          - type: string
            format: date-time
          - type: 'null'
          title: Started At
        finished_at:
          anyOf:
          - type: string
            format: date-time
          - type: 'null'
          title: Finished At
      type: object
      required:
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
      title: FitOut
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
        B_bar:
          items:
            items:
              type: number
            type: array
            minItems: 1
          type: array
          minItems: 1
          title: B Bar
        D:
          items:
            items:
              type: number
            type: array
            minItems: 1
          type: array
          minItems: 1
          title: D
        sigma:
          type: number
          exclusiveMinimum: 0.0
          title: Sigma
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
        B_hat:
          items:
            items:
              type: number
            type: array
          type: array
          title: B Hat
        sigma_hat:
          type: number
          title: Sigma Hat
        D_hat:
          items:
            items:
              type: number
            type: array
          type: array
          title: D Hat
        D_condition:
          anyOf:
          - type: number
          - type: 'null'
          title: D Condition
          description: condition number of D_hat
        confidence:
          type: number
          title: Confidence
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
      description: 'The least-squares model of the training demonstrations and its
        confidence set: with

        probability `confidence` (under x'' = A x + B u + sigma w, w ~ N(0, I)), [A,
        B] lies in

        {X : (X - [A_hat, B_hat]) D_hat (X - [A_hat, B_hat])^T <= I}.'
    MetricOut:
      properties:
        iteration:
          type: integer
          title: Iteration
        train_loss:
          type: number
          title: Train Loss
        validation_loss:
          anyOf:
          - type: number
          - type: 'null'
          title: Validation Loss
        model_losses:
          additionalProperties:
            type: number
          type: object
          title: Model Losses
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
        items:
          items:
            $ref: '#/components/schemas/MetricOut'
          type: array
          title: Items
      type: object
      required:
      - fit_id
      - items
      title: MetricsOut
    OptimizerSpec:
      properties:
        name:
          type: string
          enum:
          - rmsprop
          - adam
          - sgd
          title: Name
          default: adam
        lr:
          type: number
          maximum: 10.0
          exclusiveMinimum: 0.0
          title: Lr
          default: 0.01
        momentum:
          type: number
          exclusiveMaximum: 1.0
          minimum: 0.0
          title: Momentum
          default: 0.5
      additionalProperties: false
      type: object
      title: OptimizerSpec
      description: 'Adam by default: RMSprop (the paper''s) has no bias correction,
        so its first steps are

        about ten times lr, which threw robust fits that start from an identified
        model far off.'
    Page_DatasetOut_:
      properties:
        items:
          items:
            $ref: '#/components/schemas/DatasetOut'
          type: array
          title: Items
        next_page_token:
          anyOf:
          - type: string
          - type: 'null'
          title: Next Page Token
      type: object
      required:
      - items
      title: Page[DatasetOut]
    Page_FitOut_:
      properties:
        items:
          items:
            $ref: '#/components/schemas/FitOut'
          type: array
          title: Items
        next_page_token:
          anyOf:
          - type: string
          - type: 'null'
          title: Next Page Token
      type: object
      required:
      - items
      title: Page[FitOut]
    Page_TrajectoryIn_:
      properties:
        items:
          items:
            $ref: '#/components/schemas/TrajectoryIn'
          type: array
          title: Items
        next_page_token:
          anyOf:
          - type: string
          - type: 'null'
          title: Next Page Token
      type: object
      required:
      - items
      title: Page[TrajectoryIn]
    ProblemDetail:
      properties:
        type:
          type: string
          title: Type
        title:
          type: string
          title: Title
        status:
          type: integer
          title: Status
        detail:
          type: string
          title: Detail
        instance:
          type: string
          title: Instance
        errors:
          anyOf:
          - items:
              $ref: '#/components/schemas/FieldError'
            type: array
          - type: 'null'
          title: Errors
      type: object
      required:
      - type
      - title
      - status
      - detail
      - instance
      title: ProblemDetail
      description: The body of every error response.
    Progress:
      properties:
        iteration:
          type: integer
          title: Iteration
        total:
          type: integer
          title: Total
      type: object
      required:
      - iteration
      - total
      title: Progress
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
  securitySchemes:
    HTTPBearer:
      type: http
      scheme: bearer
