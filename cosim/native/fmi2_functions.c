/*
 * The FMI 2.0 functions of the loader (included by fmu_loader.c, whose comment says what the
 * loader does).  Every function of the standard's co-simulation interface that pythonfmu's
 * binary exports is here; each one that takes an instance refuses a handle that is not a live
 * instance of this FMU, and null pointers it would follow, with fmi2Error.
 */

EXPORT const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
EXPORT const char *fmi2GetVersion(void) { return fmi2Version; }

/* FMI 2.0 log messages are printf formats: the text's '%' are doubled into `out`. */
static void escape_percent(const char *text, char *out, size_t size) {
    size_t j = 0;
    for (size_t i = 0; text && text[i] && j + 2 < size; i++) {
        out[j++] = text[i];
        if (text[i] == '%') out[j++] = '%';
    }
    out[j] = '\0';
}

typedef struct { const fmi2CallbackFunctions *functions; fmi2String instanceName; } Logger2;

/* A message of the loader at instantiation, before there is an instance. */
static void emit2(void *context, int status, const char *category, const char *text) {
    const Logger2 *logger = context;
    if (!logger->functions || !logger->functions->logger) return;
    char escaped[4 * MESSAGE_SIZE];
    escape_percent(text, escaped, sizeof escaped);
    logger->functions->logger(logger->functions->componentEnvironment, logger->instanceName,
                              (fmi2Status)status, category, escaped);
}

/* A message of the loader about an instance. */
static void emit_for(const Tracked *t, int status, const char *text) {
    if (!t->host.logger || !passes(t, status, category_of(status, NULL))) return;
    char escaped[4 * MESSAGE_SIZE];
    escape_percent(text, escaped, sizeof escaped);
    t->host.logger(t->host.componentEnvironment, t->name, (fmi2Status)status,
                   category_of(status, NULL), escaped);
}

/* The wrapped binary's logger: counts errors, passes the message on as the host asked.
 * pythonfmu hands over plain text (not a format), so its '%' are doubled for the host. */
static void log_message2(fmi2ComponentEnvironment environment, fmi2String instanceName,
                         fmi2Status status, fmi2String category, fmi2String message, ...) {
    Tracked *t = environment;
    if (status == fmi2Fatal && t->instantiating) status = fmi2Error;  /* the host goes on */
    if (status >= fmi2Error) t->errors++;
    category = category_of(status, category);
    if (!t->host.logger || !passes(t, status, category)) return;
    char escaped[4 * MESSAGE_SIZE];
    escape_percent(message, escaped, sizeof escaped);
    t->host.logger(t->host.componentEnvironment, instanceName, status, category, escaped);
}

/* The host's arguments of fmi2Instantiate that go on to the wrapped binary unchanged. */
typedef struct {
    fmi2String instanceName;
    fmi2Type fmuType;
    fmi2String fmuGUID, fmuResourceLocation;
    fmi2Boolean visible;
} Request2;

/* The wrapped binary logs everything (loggingOn); log_message2 filters for the host. */
static void *make_instance2(Tracked *t, const void *request) {
    const Request2 *r = request;
    char location[PATH_MAX + 8];  /* the checked folder, as a URI that pythonfmu takes */
    snprintf(location, sizeof location, "file://%s", t->resources);
    return real_fmi2Instantiate(r->instanceName, r->fmuType, r->fmuGUID, location, &t->ours,
                                r->visible, fmi2True);
}

EXPORT fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                                     fmi2String fmuResourceLocation,
                                     const fmi2CallbackFunctions *functions, fmi2Boolean visible,
                                     fmi2Boolean loggingOn) {
    Logger2 logger = {functions, instanceName};
    if (fmuType != fmi2CoSimulation) {
        emit2(&logger, ERROR, "logStatusError", "fmi2Instantiate: this FMU supports co-simulation "
              "only (fmuType must be fmi2CoSimulation)");
        return NULL;
    }
    Tracked *t = calloc(1, sizeof *t);
    if (t) {
        if (functions) t->host = *functions;
        t->ours = t->host;
        t->ours.logger = log_message2;
        t->ours.componentEnvironment = t;
        t->logging_on = loggingOn;
        t->name = strdup(instanceName ? instanceName : "");
    }
    const Request2 request = {instanceName, fmuType, fmuGUID, fmuResourceLocation, visible};
    return instantiate(t, make_instance2, &request, instanceName, fmuGUID, fmuResourceLocation,
                       emit2, &logger, loggingOn);
}

static void free_wrapped2(Tracked *t) {
    for (size_t i = 0; i < t->n_states; i++) real_fmi2FreeFMUstate(t->instance, &t->states[i]);
    real_fmi2FreeInstance(t->instance);
}

EXPORT void fmi2FreeInstance(fmi2Component c) { free_instance(c, free_wrapped2); }

EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                                      const fmi2String categories[]) {
    Tracked *t = find(c);
    if (!t) return fmi2Error;
    if (nCategories > 0 && !categories)
        return refuse(t, "fmi2SetDebugLogging", "the category array is NULL for %zu categories",
                      nCategories);
    if (set_logging(t, loggingOn, nCategories, categories) != OK)
        return refuse(t, "fmi2SetDebugLogging", "out of memory");
    return fmi2OK;
}

/* ---- the FMU's state machine and the host's clock: checked on the Python side ----------- */

EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined,
                                      fmi2Real tolerance, fmi2Real startTime,
                                      fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    Tracked *t = begin_call(c);
    if (!t) return fmi2Error;
    return end_call(t, real_fmi2SetupExperiment(c, toleranceDefined, tolerance, startTime,
                                                stopTimeDefined, stopTime));
}

EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    Tracked *t = begin_call(c);
    if (!t) return fmi2Error;
    return end_call(t, real_fmi2EnterInitializationMode(c));
}

EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    Tracked *t = begin_call(c);
    if (!t) return fmi2Error;
    return end_call(t, real_fmi2ExitInitializationMode(c));
}

EXPORT fmi2Status fmi2Terminate(fmi2Component c) {
    Tracked *t = begin_call(c);
    if (!t) return fmi2Error;
    return end_call(t, real_fmi2Terminate(c));
}

EXPORT fmi2Status fmi2Reset(fmi2Component c) {
    Tracked *t = begin_call(c);
    if (!t) return fmi2Error;
    return end_call(t, real_fmi2Reset(c));
}

EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint,
                             fmi2Real communicationStepSize,
                             fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    Tracked *t = begin_call(c);
    if (!t) return fmi2Error;
    return end_call(t, real_fmi2DoStep(c, currentCommunicationPoint, communicationStepSize,
                                       noSetFMUStatePriorToCurrentPoint));
}

/* ---- values: value references and types are checked on the Python side ------------------ */

#define GET_SET(name, Value)                                                                 \
    EXPORT fmi2Status name(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,       \
                           Value value[]) {                                                  \
        Tracked *t = begin_call(c);                                                          \
        if (!t) return fmi2Error;                                                            \
        if (arrays_missing(t, #name, vr, nvr, value)                                         \
            || reserved_reference(t, #name, vr, nvr))                                        \
            return fmi2Error;                                                                \
        return end_call(t, real_##name(c, vr, nvr, value));                                  \
    }
GET_SET(fmi2GetReal, fmi2Real)
GET_SET(fmi2GetInteger, fmi2Integer)
GET_SET(fmi2GetBoolean, fmi2Boolean)
GET_SET(fmi2GetString, fmi2String)
GET_SET(fmi2SetReal, const fmi2Real)
GET_SET(fmi2SetInteger, const fmi2Integer)
GET_SET(fmi2SetBoolean, const fmi2Boolean)

EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                const fmi2String value[]) {
    Tracked *t = begin_call(c);
    if (!t) return fmi2Error;
    if (arrays_missing(t, "fmi2SetString", vr, nvr, value)
        || reserved_reference(t, "fmi2SetString", vr, nvr)
        || string_missing(t, "fmi2SetString", value, nvr)
        || string_not_utf8(t, "fmi2SetString", value, nvr))
        return fmi2Error;
    return end_call(t, real_fmi2SetString(c, vr, nvr, value));
}

/* ---- FMU states ------------------------------------------------------------------------- */

/* A state passed back in *FMUstate is replaced, as the standard allows (pythonfmu would leak it). */
static fmi2Status get_state2(Tracked *t, fmi2Component c, fmi2FMUstate *state) {
    if (*state && has_state(t, *state)) {
        untrack_state(t, *state);
        real_fmi2FreeFMUstate(c, state);
    }
    *state = NULL;
    fmi2Status status = real_fmi2GetFMUstate(c, state);
    if (*state && track_state(t, *state) != 0) {
        real_fmi2FreeFMUstate(c, state);
        *state = NULL;
        return (fmi2Status)refuse(t, "fmi2GetFMUstate", "out of memory");
    }
    return status;
}

EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    Tracked *t = begin_call(c);
    if (!t) return fmi2Error;
    if (pointer_missing(t, "fmi2GetFMUstate", FMUstate, "the FMUstate pointer")) return fmi2Error;
    return end_call(t, get_state2(t, c, FMUstate));
}

EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    Tracked *t = begin_call(c);
    if (!t) return fmi2Error;
    if (state_not_live(t, "fmi2SetFMUstate", FMUstate)) return fmi2Error;
    return end_call(t, real_fmi2SetFMUstate(c, FMUstate));
}

/* A null pointer or state is ignored, as the standard says, and the freed state becomes NULL.
 * fmusim 0.0.39 passes the state itself where a pointer to it is due: that state is freed too,
 * with a warning message (it cannot be mistaken for a pointer to a host variable). */
static fmi2Status free_state2(Tracked *t, fmi2Component c, fmi2FMUstate *state) {
    if (has_state(t, state)) {
        fmi2FMUstate passed = (fmi2FMUstate)state;
        untrack_state(t, passed);
        real_fmi2FreeFMUstate(c, &passed);
        emit_for(t, WARNING, "fmi2FreeFMUstate: the argument is the FMU state itself, not a "
                 "pointer to it; the state was freed");
        return fmi2OK;  /* done: fmusim stops on a Warning */
    }
    if (!*state) return fmi2OK;
    if (!has_state(t, *state))
        return (fmi2Status)refuse(t, "fmi2FreeFMUstate", "the FMU state %p is not a live state of "
                                  "this instance (freed, or made by another)", *state);
    untrack_state(t, *state);
    fmi2Status status = real_fmi2FreeFMUstate(c, state);
    *state = NULL;
    return status;
}

EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    Tracked *t = begin_call(c);
    if (!t) return fmi2Error;
    if (!FMUstate) return fmi2OK;
    return end_call(t, free_state2(t, c, FMUstate));
}

EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    Tracked *t = begin_call(c);
    if (!t) return fmi2Error;
    if (state_not_live(t, "fmi2SerializedFMUstateSize", FMUstate)
        || pointer_missing(t, "fmi2SerializedFMUstateSize", size, "the size pointer"))
        return fmi2Error;
    return end_call(t, real_fmi2SerializedFMUstateSize(c, FMUstate, size));
}

/* pythonfmu copies `size` bytes whatever the state's length: the loader asks for the length
 * first and refuses a smaller array (a larger one gets the state and is left as it is after). */
static fmi2Status serialize2(Tracked *t, fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[],
                             size_t size) {
    size_t needed = 0;
    fmi2Status status = real_fmi2SerializedFMUstateSize(c, state, &needed);
    if (status > fmi2Warning) return status;
    if (size < needed)
        return (fmi2Status)refuse(t, "fmi2SerializeFMUstate", "the byte array holds %zu bytes; "
                                  "the state needs %zu (fmi2SerializedFMUstateSize)", size, needed);
    return real_fmi2SerializeFMUstate(c, state, bytes, needed);
}

EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate,
                                        fmi2Byte serializedState[], size_t size) {
    Tracked *t = begin_call(c);
    if (!t) return fmi2Error;
    if (state_not_live(t, "fmi2SerializeFMUstate", FMUstate)
        || pointer_missing(t, "fmi2SerializeFMUstate", serializedState, "the byte array"))
        return fmi2Error;
    return end_call(t, serialize2(t, c, FMUstate, serializedState, size));
}

/* Bytes that are not a state of this FMU are refused here, not at fmi2SetFMUstate: the
 * Python side marks them (see fmu_common/slave_core.py), the loader frees the mark.  The
 * host's *state is replaced (and a live state there freed, as in fmi2GetFMUstate) only when
 * the bytes are accepted: a refusal leaves it as it was. */
static fmi2Status deserialize2(Tracked *t, fmi2Component c, const fmi2Byte bytes[], size_t size,
                               fmi2FMUstate *state) {
    fmi2FMUstate made = NULL;
    fmi2Status status = real_fmi2DeSerializeFMUstate(c, bytes, size, &made);
    char why[MESSAGE_SIZE] = "";
    if (status > fmi2Warning || !made) return status;
    if (!invalid_state(made, why, sizeof why) && track_state(t, made) == 0) {
        if (*state && has_state(t, *state)) {
            untrack_state(t, *state);
            real_fmi2FreeFMUstate(c, state);
        }
        *state = made;
        return status;
    }
    real_fmi2FreeFMUstate(c, &made);
    return (fmi2Status)refuse(t, "fmi2DeSerializeFMUstate", "%zu bytes refused: %s", size,
                              why[0] ? why : "out of memory");
}

EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[],
                                          size_t size, fmi2FMUstate *FMUstate) {
    Tracked *t = begin_call(c);
    if (!t) return fmi2Error;
    if ((size > 0 && pointer_missing(t, "fmi2DeSerializeFMUstate", serializedState, "the byte array"))
        || pointer_missing(t, "fmi2DeSerializeFMUstate", FMUstate, "the FMUstate pointer"))
        return fmi2Error;
    return end_call(t, deserialize2(t, c, serializedState ? serializedState : (const fmi2Byte *)"",
                                    size, FMUstate));
}

/* ---- what pythonfmu answers itself (Error or Discard with a message, where not supported) -- */

EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[],
                                               size_t nUnknown, const fmi2ValueReference vKnown_ref[],
                                               size_t nKnown, const fmi2Real dvKnown[],
                                               fmi2Real dvUnknown[]) {
    Tracked *t = begin_call(c);
    if (!t) return fmi2Error;
    return end_call(t, real_fmi2GetDirectionalDerivative(c, vUnknown_ref, nUnknown, vKnown_ref,
                                                         nKnown, dvKnown, dvUnknown));
}

EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                              size_t nvr, const fmi2Integer order[],
                                              const fmi2Real value[]) {
    Tracked *t = begin_call(c);
    if (!t) return fmi2Error;
    return end_call(t, real_fmi2SetRealInputDerivatives(c, vr, nvr, order, value));
}

EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                               size_t nvr, const fmi2Integer order[],
                                               fmi2Real value[]) {
    Tracked *t = begin_call(c);
    if (!t) return fmi2Error;
    return end_call(t, real_fmi2GetRealOutputDerivatives(c, vr, nvr, order, value));
}

EXPORT fmi2Status fmi2CancelStep(fmi2Component c) {
    Tracked *t = begin_call(c);
    if (!t) return fmi2Error;
    return end_call(t, real_fmi2CancelStep(c));
}

#define STATUS_INQUIRY(name, Value)                                                          \
    EXPORT fmi2Status name(fmi2Component c, const fmi2StatusKind s, Value *value) {          \
        Tracked *t = begin_call(c);                                                          \
        if (!t) return fmi2Error;                                                            \
        if (pointer_missing(t, #name, value, "the value pointer")) return fmi2Error;         \
        return end_call(t, real_##name(c, s, value));                                        \
    }
STATUS_INQUIRY(fmi2GetStatus, fmi2Status)
STATUS_INQUIRY(fmi2GetIntegerStatus, fmi2Integer)
STATUS_INQUIRY(fmi2GetBooleanStatus, fmi2Boolean)
STATUS_INQUIRY(fmi2GetStringStatus, fmi2String)

/* fmi2LastSuccessfulTime is the FMU's own time, the end of its last accepted step (or its
 * start time): pythonfmu answers the communication point of the last doStep, even a refused
 * one (NaN after doStep(NaN, h)). */
EXPORT fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    Tracked *t = begin_call(c);
    if (!t) return fmi2Error;
    if (pointer_missing(t, "fmi2GetRealStatus", value, "the value pointer")) return fmi2Error;
    const fmi2ValueReference vr = START_TIME_VR;
    if (s == fmi2LastSuccessfulTime && real_fmi2GetReal(c, &vr, 1, value) == fmi2OK && !t->errors)
        return fmi2OK;
    t->errors = 0;
    return end_call(t, real_fmi2GetRealStatus(c, s, value));
}
