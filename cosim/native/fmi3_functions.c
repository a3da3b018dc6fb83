/*
 * The FMI 3.0 functions of the loader (included by fmu_loader.c, whose comment says what the
 * loader does).  The FMU is a co-simulation FMU with Float64, Int32, Boolean and String
 * variables, without event mode, clocks, structural parameters or derivatives.  What it has
 * goes to the wrapped binary; every other function is answered here with fmi3Error and a
 * message (pythonfmu3 would throw a C++ exception through the C interface from most of them,
 * which aborts the host, or call Python for a variable it cannot have).  Each function that
 * takes an instance refuses a handle that is not a live instance of this FMU, and null
 * pointers it would follow, with fmi3Error.
 */

EXPORT const char *fmi3GetVersion(void) { return fmi3Version; }

typedef struct { fmi3InstanceEnvironment environment; fmi3LogMessageCallback logMessage; } Logger3;

/* A message of the loader at instantiation, before there is an instance. */
static void emit3(void *context, int status, const char *category, const char *text) {
    const Logger3 *logger = context;
    if (logger->logMessage) logger->logMessage(logger->environment, (fmi3Status)status, category, text);
}

/* A message of the loader about an instance. */
static void emit_for(const Tracked *t, int status, const char *text) {
    const char *category = category_of(status, NULL);
    if (t->logMessage && passes(t, status, category))
        t->logMessage(t->environment, (fmi3Status)status, category, text);
}

/* The wrapped binary's callbacks: count errors, pass messages on as the host asked. */
static void log_message3(fmi3InstanceEnvironment environment, fmi3Status status, fmi3String category,
                         fmi3String message) {
    Tracked *t = environment;
    if (status == fmi3Fatal && t->instantiating) status = fmi3Error;  /* the host goes on */
    if (status >= fmi3Error) t->errors++;
    category = category_of(status, category);
    if (t->logMessage && passes(t, status, category))
        t->logMessage(t->environment, status, category, message);
}

static void update3(fmi3InstanceEnvironment environment, fmi3Float64 intermediateUpdateTime,
                    fmi3Boolean intermediateVariableSetRequested,
                    fmi3Boolean intermediateVariableGetAllowed, fmi3Boolean intermediateStepFinished,
                    fmi3Boolean canReturnEarly, fmi3Boolean *earlyReturnRequested,
                    fmi3Float64 *earlyReturnTime) {
    Tracked *t = environment;
    t->intermediateUpdate(t->environment, intermediateUpdateTime, intermediateVariableSetRequested,
                          intermediateVariableGetAllowed, intermediateStepFinished, canReturnEarly,
                          earlyReturnRequested, earlyReturnTime);
}

/* The host's arguments of fmi3InstantiateCoSimulation that go on to the wrapped binary unchanged. */
typedef struct {
    fmi3String instanceName, instantiationToken, resourcePath;
    fmi3Boolean visible, eventModeUsed, earlyReturnAllowed;
    const fmi3ValueReference *requiredIntermediateVariables;
    size_t nRequiredIntermediateVariables;
} Request3;

/* The wrapped binary logs everything (loggingOn); log_message3 filters for the host. */
static void *make_instance3(Tracked *t, const void *request) {
    const Request3 *r = request;
    return real_fmi3InstantiateCoSimulation(
        r->instanceName, r->instantiationToken, t->resources, r->visible, fmi3True,
        r->eventModeUsed, r->earlyReturnAllowed, r->requiredIntermediateVariables,
        r->nRequiredIntermediateVariables, t, log_message3, t->intermediateUpdate ? update3 : NULL);
}

EXPORT fmi3Instance fmi3InstantiateCoSimulation(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
    fmi3Boolean earlyReturnAllowed, const fmi3ValueReference requiredIntermediateVariables[],
    size_t nRequiredIntermediateVariables, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3IntermediateUpdateCallback intermediateUpdate) {
    Logger3 logger = {instanceEnvironment, logMessage};
    if (eventModeUsed) {
        emit3(&logger, ERROR, "logStatusError", "fmi3InstantiateCoSimulation: this FMU has no "
              "event mode (hasEventMode is false): eventModeUsed must be false");
        return NULL;
    }
    Tracked *t = calloc(1, sizeof *t);
    if (t) {
        t->environment = instanceEnvironment;
        t->logMessage = logMessage;
        t->intermediateUpdate = intermediateUpdate;
        t->logging_on = loggingOn;
        t->name = strdup(instanceName ? instanceName : "");
    }
    const Request3 request = {instanceName, instantiationToken, resourcePath, visible, eventModeUsed,
                              earlyReturnAllowed, requiredIntermediateVariables,
                              nRequiredIntermediateVariables};
    return instantiate(t, make_instance3, &request, instanceName, instantiationToken, resourcePath,
                       emit3, &logger, loggingOn);
}

EXPORT fmi3Instance fmi3InstantiateModelExchange(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage) {
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    Logger3 logger = {instanceEnvironment, logMessage};
    emit3(&logger, ERROR, "logStatusError",
          "fmi3InstantiateModelExchange: this FMU supports co-simulation only");
    return NULL;
}

EXPORT fmi3Instance fmi3InstantiateScheduledExecution(
    fmi3String instanceName, fmi3String instantiationToken, fmi3String resourcePath,
    fmi3Boolean visible, fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
    fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
    fmi3LockPreemptionCallback lockPreemption, fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName, (void)instantiationToken, (void)resourcePath, (void)visible, (void)loggingOn;
    (void)clockUpdate, (void)lockPreemption, (void)unlockPreemption;
    Logger3 logger = {instanceEnvironment, logMessage};
    emit3(&logger, ERROR, "logStatusError",
          "fmi3InstantiateScheduledExecution: this FMU supports co-simulation only");
    return NULL;
}

static void free_wrapped3(Tracked *t) {
    for (size_t i = 0; i < t->n_states; i++) real_fmi3FreeFMUState(t->instance, &t->states[i]);
    real_fmi3FreeInstance(t->instance);
}

EXPORT void fmi3FreeInstance(fmi3Instance instance) { free_instance(instance, free_wrapped3); }

EXPORT fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                                      const fmi3String categories[]) {
    Tracked *t = find(instance);
    if (!t) return fmi3Error;
    if (nCategories > 0 && !categories)
        return refuse(t, "fmi3SetDebugLogging", "the category array is NULL for %zu categories",
                      nCategories);
    if (set_logging(t, loggingOn, nCategories, categories) != OK)
        return refuse(t, "fmi3SetDebugLogging", "out of memory");
    return fmi3OK;
}

/* ---- the FMU's state machine and the host's clock: checked on the Python side ----------- */

/* pythonfmu3 0.3.4 drops the start time; it is passed on here, after the FMU entered
 * initialization mode, by setting the reserved value reference START_TIME_VR (see
 * fmu_common/host_protocol.py), as fmi2SetupExperiment gives it in FMI 2.0. */
static fmi3Status enter_initialization3(const Tracked *t, fmi3Instance instance,
                                        fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                        fmi3Float64 startTime, fmi3Boolean stopTimeDefined,
                                        fmi3Float64 stopTime) {
    if (!isfinite(startTime))  /* refused before the FMU enters initialization mode */
        return (fmi3Status)refuse(t, "fmi3EnterInitializationMode", "start time %.17g is not finite",
                                  startTime);
    fmi3Status status = real_fmi3EnterInitializationMode(instance, toleranceDefined, tolerance,
                                                         startTime, stopTimeDefined, stopTime);
    if (status > fmi3Warning || t->errors) return status;  /* refused: the start time stays */
    const fmi3ValueReference vr = START_TIME_VR;
    fmi3Status passed = real_fmi3SetFloat64(instance, &vr, 1, &startTime, 1);
    return passed > status ? passed : status;
}

EXPORT fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                              fmi3Float64 tolerance, fmi3Float64 startTime,
                                              fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    Tracked *t = begin_call(instance);
    if (!t) return fmi3Error;
    return end_call(t, enter_initialization3(t, instance, toleranceDefined, tolerance, startTime,
                                             stopTimeDefined, stopTime));
}

EXPORT fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    Tracked *t = begin_call(instance);
    if (!t) return fmi3Error;
    return end_call(t, real_fmi3ExitInitializationMode(instance));
}

EXPORT fmi3Status fmi3Terminate(fmi3Instance instance) {
    Tracked *t = begin_call(instance);
    if (!t) return fmi3Error;
    return end_call(t, real_fmi3Terminate(instance));
}

EXPORT fmi3Status fmi3Reset(fmi3Instance instance) {
    Tracked *t = begin_call(instance);
    if (!t) return fmi3Error;
    return end_call(t, real_fmi3Reset(instance));
}

/* pythonfmu3 sets only lastSuccessfulTime (and terminateSimulation if asked): the other outputs
 * are set here, as this FMU never needs event handling and never returns early.  After a step
 * that was not accepted, pythonfmu3's lastSuccessfulTime is the requested communication point
 * (even NaN or inf): it is replaced by the FMU's own time, read through START_TIME_VR. */
static fmi3Status do_step3(Tracked *tracked, fmi3Instance instance, fmi3Float64 t, fmi3Float64 h,
                           fmi3Boolean noSetPrior, fmi3Boolean *eventHandlingNeeded,
                           fmi3Boolean *terminateSimulation, fmi3Boolean *earlyReturn,
                           fmi3Float64 *lastSuccessfulTime) {
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;
    fmi3Status status = real_fmi3DoStep(instance, t, h, noSetPrior, eventHandlingNeeded,
                                        terminateSimulation, earlyReturn, lastSuccessfulTime);
    if (status == fmi3OK && !tracked->errors) return status;
    int errors = tracked->errors;
    const fmi3ValueReference vr = START_TIME_VR;
    fmi3Float64 time;
    if (real_fmi3GetFloat64(instance, &vr, 1, &time, 1) == fmi3OK && tracked->errors == errors)
        *lastSuccessfulTime = time;
    tracked->errors = errors;
    return status;
}

EXPORT fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                             fmi3Float64 communicationStepSize,
                             fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                             fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                             fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    Tracked *t = begin_call(instance);
    if (!t) return fmi3Error;
    if (pointer_missing(t, "fmi3DoStep", eventHandlingNeeded, "eventHandlingNeeded")
        || pointer_missing(t, "fmi3DoStep", terminateSimulation, "terminateSimulation")
        || pointer_missing(t, "fmi3DoStep", earlyReturn, "earlyReturn")
        || pointer_missing(t, "fmi3DoStep", lastSuccessfulTime, "lastSuccessfulTime"))
        return fmi3Error;
    return end_call(t, do_step3(t, instance, currentCommunicationPoint, communicationStepSize,
                                noSetFMUStatePriorToCurrentPoint, eventHandlingNeeded,
                                terminateSimulation, earlyReturn, lastSuccessfulTime));
}

/* ---- values: value references and types are checked on the Python side ------------------ */

/* Every variable is a scalar: one value per value reference. */
static int not_scalars(const Tracked *t, const char *function, size_t nvr, size_t nValues) {
    if (nvr == nValues) return 0;
    refuse(t, function, "nValues = %zu for %zu value references: every variable of this FMU is a "
           "scalar (one value each)", nValues, nvr);
    return 1;
}

#define GET_SET(name, Value)                                                                 \
    EXPORT fmi3Status name(fmi3Instance instance, const fmi3ValueReference valueReferences[], \
                           size_t nValueReferences, Value values[], size_t nValues) {        \
        Tracked *t = begin_call(instance);                                                   \
        if (!t) return fmi3Error;                                                            \
        if (arrays_missing(t, #name, valueReferences, nValueReferences, values)              \
            || not_scalars(t, #name, nValueReferences, nValues)                              \
            || reserved_reference(t, #name, valueReferences, nValueReferences))              \
            return fmi3Error;                                                                \
        return end_call(t, real_##name(instance, valueReferences, nValueReferences, values,  \
                                       nValues));                                            \
    }
GET_SET(fmi3GetFloat64, fmi3Float64)
GET_SET(fmi3GetInt32, fmi3Int32)
GET_SET(fmi3GetBoolean, fmi3Boolean)
GET_SET(fmi3GetString, fmi3String)
GET_SET(fmi3SetFloat64, const fmi3Float64)
GET_SET(fmi3SetInt32, const fmi3Int32)
GET_SET(fmi3SetBoolean, const fmi3Boolean)

EXPORT fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const fmi3String values[], size_t nValues) {
    Tracked *t = begin_call(instance);
    if (!t) return fmi3Error;
    if (arrays_missing(t, "fmi3SetString", valueReferences, nValueReferences, values)
        || not_scalars(t, "fmi3SetString", nValueReferences, nValues)
        || reserved_reference(t, "fmi3SetString", valueReferences, nValueReferences)
        || string_missing(t, "fmi3SetString", values, nValues)
        || string_not_utf8(t, "fmi3SetString", values, nValues))
        return fmi3Error;
    return end_call(t, real_fmi3SetString(instance, valueReferences, nValueReferences, values,
                                          nValues));
}

/* A type this FMU has no variable of: every value reference is wrong (none: nothing to do). */
static fmi3Status no_variable_of(fmi3Instance instance, const char *function, const char *type,
                                 const fmi3ValueReference valueReferences[], size_t n) {
    Tracked *t = find(instance);
    if (!t) return fmi3Error;
    if (n == 0) return fmi3OK;
    if (!valueReferences) return refuse(t, function, "the value reference array is NULL");
    return refuse(t, function, "value reference %u (asked for as %s): this FMU has no %s "
                  "variables (its variables are Float64, Int32, Boolean and String)",
                  valueReferences[0], type, type);
}

#define NO_VARIABLES(type, Value)                                                            \
    EXPORT fmi3Status fmi3Get##type(fmi3Instance instance, const fmi3ValueReference valueReferences[], \
                                    size_t nValueReferences, Value values[], size_t nValues) { \
        (void)values, (void)nValues;                                                         \
        return no_variable_of(instance, "fmi3Get" #type, #type, valueReferences, nValueReferences); \
    }                                                                                        \
    EXPORT fmi3Status fmi3Set##type(fmi3Instance instance, const fmi3ValueReference valueReferences[], \
                                    size_t nValueReferences, const Value values[], size_t nValues) { \
        (void)values, (void)nValues;                                                         \
        return no_variable_of(instance, "fmi3Set" #type, #type, valueReferences, nValueReferences); \
    }
NO_VARIABLES(Float32, fmi3Float32)
NO_VARIABLES(Int8, fmi3Int8)
NO_VARIABLES(UInt8, fmi3UInt8)
NO_VARIABLES(Int16, fmi3Int16)
NO_VARIABLES(UInt16, fmi3UInt16)
NO_VARIABLES(UInt32, fmi3UInt32)
NO_VARIABLES(Int64, fmi3Int64)
NO_VARIABLES(UInt64, fmi3UInt64)

EXPORT fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, size_t valueSizes[], fmi3Binary values[],
                                size_t nValues) {
    (void)valueSizes, (void)values, (void)nValues;
    return no_variable_of(instance, "fmi3GetBinary", "Binary", valueReferences, nValueReferences);
}

EXPORT fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                                size_t nValueReferences, const size_t valueSizes[],
                                const fmi3Binary values[], size_t nValues) {
    (void)valueSizes, (void)values, (void)nValues;
    return no_variable_of(instance, "fmi3SetBinary", "Binary", valueReferences, nValueReferences);
}

EXPORT fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, fmi3Clock values[]) {
    (void)values;
    return no_variable_of(instance, "fmi3GetClock", "Clock", valueReferences, nValueReferences);
}

EXPORT fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference valueReferences[],
                               size_t nValueReferences, const fmi3Clock values[]) {
    (void)values;
    return no_variable_of(instance, "fmi3SetClock", "Clock", valueReferences, nValueReferences);
}

/* ---- FMU states ------------------------------------------------------------------------- */

/* A state passed back in *FMUState is replaced, as the standard allows (pythonfmu3 would leak it). */
static fmi3Status get_state3(Tracked *t, fmi3Instance instance, fmi3FMUState *state) {
    if (*state && has_state(t, *state)) {
        untrack_state(t, *state);
        real_fmi3FreeFMUState(instance, state);
    }
    *state = NULL;
    fmi3Status status = real_fmi3GetFMUState(instance, state);
    if (*state && track_state(t, *state) != 0) {
        real_fmi3FreeFMUState(instance, state);
        *state = NULL;
        return (fmi3Status)refuse(t, "fmi3GetFMUState", "out of memory");
    }
    return status;
}

EXPORT fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    Tracked *t = begin_call(instance);
    if (!t) return fmi3Error;
    if (pointer_missing(t, "fmi3GetFMUState", FMUState, "the FMUState pointer")) return fmi3Error;
    return end_call(t, get_state3(t, instance, FMUState));
}

EXPORT fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    Tracked *t = begin_call(instance);
    if (!t) return fmi3Error;
    if (state_not_live(t, "fmi3SetFMUState", FMUState)) return fmi3Error;
    return end_call(t, real_fmi3SetFMUState(instance, FMUState));
}

/* A null pointer or state is ignored, as the standard says, and the freed state becomes NULL.
 * fmusim 0.0.39 passes the state itself where a pointer to it is due: that state is freed too,
 * with a warning message (it cannot be mistaken for a pointer to a host variable). */
static fmi3Status free_state3(Tracked *t, fmi3Instance instance, fmi3FMUState *state) {
    if (has_state(t, state)) {
        fmi3FMUState passed = (fmi3FMUState)state;
        untrack_state(t, passed);
        real_fmi3FreeFMUState(instance, &passed);
        emit_for(t, WARNING, "fmi3FreeFMUState: the argument is the FMU state itself, not a "
                 "pointer to it; the state was freed");
        return fmi3OK;  /* done: fmusim stops on a Warning */
    }
    if (!*state) return fmi3OK;
    if (!has_state(t, *state))
        return (fmi3Status)refuse(t, "fmi3FreeFMUState", "the FMU state %p is not a live state of "
                                  "this instance (freed, or made by another)", *state);
    untrack_state(t, *state);
    fmi3Status status = real_fmi3FreeFMUState(instance, state);
    *state = NULL;
    return status;
}

EXPORT fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    Tracked *t = begin_call(instance);
    if (!t) return fmi3Error;
    if (!FMUState) return fmi3OK;
    return end_call(t, free_state3(t, instance, FMUState));
}

EXPORT fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    Tracked *t = begin_call(instance);
    if (!t) return fmi3Error;
    if (state_not_live(t, "fmi3SerializedFMUStateSize", FMUState)
        || pointer_missing(t, "fmi3SerializedFMUStateSize", size, "the size pointer"))
        return fmi3Error;
    return end_call(t, real_fmi3SerializedFMUStateSize(instance, FMUState, size));
}

/* pythonfmu3 copies `size` bytes whatever the state's length: the loader asks for the length
 * first and refuses a smaller array (a larger one gets the state and is left as it is after). */
static fmi3Status serialize3(Tracked *t, fmi3Instance instance, fmi3FMUState state, fmi3Byte bytes[],
                             size_t size) {
    size_t needed = 0;
    fmi3Status status = real_fmi3SerializedFMUStateSize(instance, state, &needed);
    if (status > fmi3Warning) return status;
    if (size < needed)
        return (fmi3Status)refuse(t, "fmi3SerializeFMUState", "the byte array holds %zu bytes; "
                                  "the state needs %zu (fmi3SerializedFMUStateSize)", size, needed);
    return real_fmi3SerializeFMUState(instance, state, bytes, needed);
}

EXPORT fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState,
                                        fmi3Byte serializedState[], size_t size) {
    Tracked *t = begin_call(instance);
    if (!t) return fmi3Error;
    if (state_not_live(t, "fmi3SerializeFMUState", FMUState)
        || pointer_missing(t, "fmi3SerializeFMUState", serializedState, "the byte array"))
        return fmi3Error;
    return end_call(t, serialize3(t, instance, FMUState, serializedState, size));
}

/* Bytes that are not a state of this FMU are refused here, not at fmi3SetFMUState: the
 * Python side marks them (see fmu_common/slave_core.py), the loader frees the mark. */
static fmi3Status deserialize3(Tracked *t, fmi3Instance instance, const fmi3Byte bytes[], size_t size,
                               fmi3FMUState *state) {
    fmi3FMUState made = NULL;  /* *state is replaced only when the bytes are accepted */
    fmi3Status status = real_fmi3DeserializeFMUState(instance, bytes, size, &made);
    char why[MESSAGE_SIZE] = "";
    if (status > fmi3Warning || !made) return status;
    if (!invalid_state(made, why, sizeof why) && track_state(t, made) == 0) {
        if (*state && has_state(t, *state)) {  /* replaced, as in fmi3GetFMUState */
            untrack_state(t, *state);
            real_fmi3FreeFMUState(instance, state);
        }
        *state = made;
        return status;
    }
    real_fmi3FreeFMUState(instance, &made);
    return (fmi3Status)refuse(t, "fmi3DeserializeFMUState", "%zu bytes refused: %s", size,
                              why[0] ? why : "out of memory");
}

EXPORT fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[],
                                          size_t size, fmi3FMUState *FMUState) {
    Tracked *t = begin_call(instance);
    if (!t) return fmi3Error;
    if ((size > 0 && pointer_missing(t, "fmi3DeserializeFMUState", serializedState, "the byte array"))
        || pointer_missing(t, "fmi3DeserializeFMUState", FMUState, "the FMUState pointer"))
        return fmi3Error;
    return end_call(t, deserialize3(t, instance, serializedState ? serializedState : (const fmi3Byte *)"",
                                    size, FMUState));
}

/* ---- what this FMU does not have -------------------------------------------------------- */

/* The refusals below take the standard's arguments and use only the instance. */
#pragma GCC diagnostic ignored "-Wunused-parameter"

/* Refuse `function` on `instance` because `why`. */
static fmi3Status not_available(fmi3Instance instance, const char *function, const char *why) {
    return (fmi3Status)refuse(find(instance), function, "%s", why);
}

#define NOT_AVAILABLE(name, why, ...)                                                        \
    EXPORT fmi3Status name(fmi3Instance instance, __VA_ARGS__) { return not_available(instance, #name, why); }
#define NOT_AVAILABLE0(name, why)                                                            \
    EXPORT fmi3Status name(fmi3Instance instance) { return not_available(instance, #name, why); }

#define NO_STRUCTURAL "this FMU has no structural parameters (no configuration mode)"
#define NO_EVENTS "this FMU has no event mode (hasEventMode is false) and no clocks"
#define CO_SIMULATION "a model-exchange function: this FMU supports co-simulation only"
#define SCHEDULED "a scheduled-execution function: this FMU supports co-simulation only"

NOT_AVAILABLE0(fmi3EnterConfigurationMode, NO_STRUCTURAL)
NOT_AVAILABLE0(fmi3ExitConfigurationMode, NO_STRUCTURAL)
NOT_AVAILABLE0(fmi3EnterEventMode, NO_EVENTS)
NOT_AVAILABLE0(fmi3EnterStepMode, "step mode is entered from event mode, which this FMU does not "
               "have (hasEventMode is false): after initialization it is in step mode")
NOT_AVAILABLE0(fmi3EvaluateDiscreteStates, NO_EVENTS)
NOT_AVAILABLE(fmi3UpdateDiscreteStates, NO_EVENTS, fmi3Boolean *discreteStatesNeedUpdate,
              fmi3Boolean *terminateSimulation, fmi3Boolean *nominalsOfContinuousStatesChanged,
              fmi3Boolean *valuesOfContinuousStatesChanged, fmi3Boolean *nextEventTimeDefined,
              fmi3Float64 *nextEventTime)
NOT_AVAILABLE(fmi3GetIntervalDecimal, NO_EVENTS, const fmi3ValueReference valueReferences[],
              size_t nValueReferences, fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[])
NOT_AVAILABLE(fmi3GetIntervalFraction, NO_EVENTS, const fmi3ValueReference valueReferences[],
              size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[],
              fmi3IntervalQualifier qualifiers[])
NOT_AVAILABLE(fmi3GetShiftDecimal, NO_EVENTS, const fmi3ValueReference valueReferences[],
              size_t nValueReferences, fmi3Float64 shifts[])
NOT_AVAILABLE(fmi3GetShiftFraction, NO_EVENTS, const fmi3ValueReference valueReferences[],
              size_t nValueReferences, fmi3UInt64 counters[], fmi3UInt64 resolutions[])
NOT_AVAILABLE(fmi3SetIntervalDecimal, NO_EVENTS, const fmi3ValueReference valueReferences[],
              size_t nValueReferences, const fmi3Float64 intervals[])
NOT_AVAILABLE(fmi3SetIntervalFraction, NO_EVENTS, const fmi3ValueReference valueReferences[],
              size_t nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])
NOT_AVAILABLE(fmi3SetShiftDecimal, NO_EVENTS, const fmi3ValueReference valueReferences[],
              size_t nValueReferences, const fmi3Float64 shifts[])
NOT_AVAILABLE(fmi3SetShiftFraction, NO_EVENTS, const fmi3ValueReference valueReferences[],
              size_t nValueReferences, const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])
NOT_AVAILABLE(fmi3GetNumberOfVariableDependencies, "per-element dependencies are not provided "
              "(providesPerElementDependencies is false): see the modelDescription's ModelStructure",
              fmi3ValueReference valueReference, size_t *nDependencies)
NOT_AVAILABLE(fmi3GetVariableDependencies, "per-element dependencies are not provided "
              "(providesPerElementDependencies is false): see the modelDescription's ModelStructure",
              fmi3ValueReference dependent, size_t elementIndicesOfDependent[],
              fmi3ValueReference independents[], size_t elementIndicesOfIndependents[],
              fmi3DependencyKind dependencyKinds[], size_t nDependencies)
NOT_AVAILABLE(fmi3GetDirectionalDerivative, "directional derivatives are not provided "
              "(providesDirectionalDerivatives is false)",
              const fmi3ValueReference unknowns[], size_t nUnknowns, const fmi3ValueReference knowns[],
              size_t nKnowns, const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[],
              size_t nSensitivity)
NOT_AVAILABLE(fmi3GetAdjointDerivative, "adjoint derivatives are not provided "
              "(providesAdjointDerivatives is false)",
              const fmi3ValueReference unknowns[], size_t nUnknowns, const fmi3ValueReference knowns[],
              size_t nKnowns, const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[],
              size_t nSensitivity)
NOT_AVAILABLE(fmi3GetOutputDerivatives, "output derivatives are not provided "
              "(maxOutputDerivativeOrder is 0)",
              const fmi3ValueReference valueReferences[], size_t nValueReferences,
              const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues)
NOT_AVAILABLE0(fmi3EnterContinuousTimeMode, CO_SIMULATION)
NOT_AVAILABLE(fmi3CompletedIntegratorStep, CO_SIMULATION,
              fmi3Boolean noSetFMUStatePriorToCurrentPoint, fmi3Boolean *enterEventMode,
              fmi3Boolean *terminateSimulation)
NOT_AVAILABLE(fmi3SetTime, CO_SIMULATION, fmi3Float64 time)
NOT_AVAILABLE(fmi3SetContinuousStates, CO_SIMULATION, const fmi3Float64 continuousStates[],
              size_t nContinuousStates)
NOT_AVAILABLE(fmi3GetContinuousStateDerivatives, CO_SIMULATION, fmi3Float64 derivatives[],
              size_t nContinuousStates)
NOT_AVAILABLE(fmi3GetEventIndicators, CO_SIMULATION, fmi3Float64 eventIndicators[],
              size_t nEventIndicators)
NOT_AVAILABLE(fmi3GetContinuousStates, CO_SIMULATION, fmi3Float64 continuousStates[],
              size_t nContinuousStates)
NOT_AVAILABLE(fmi3GetNominalsOfContinuousStates, CO_SIMULATION, fmi3Float64 nominals[],
              size_t nContinuousStates)
NOT_AVAILABLE(fmi3GetNumberOfEventIndicators, CO_SIMULATION, size_t *nEventIndicators)
NOT_AVAILABLE(fmi3GetNumberOfContinuousStates, CO_SIMULATION, size_t *nContinuousStates)
NOT_AVAILABLE(fmi3ActivateModelPartition, SCHEDULED, fmi3ValueReference clockReference,
              fmi3Float64 activationTime)
