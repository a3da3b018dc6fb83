/*
 * A native FMI host on FMI Library (FMIL) that drives one FMU (FMI 2.0 or 3.0) call by call,
 * from a script on stdin, and prints the status of every call: for tests of what an FMU does
 * with calls a host should not make.
 *
 *   fmil_probe FMU.fmu < SCRIPT
 *
 * One command per line (blank lines and lines starting with # are skipped):
 *
 *   instantiate LOGGING          instantiate (co-simulation), debug logging 0 or 1
 *   setup T                      fmi2SetupExperiment with start time T (FMI 2.0)
 *   enter T                      enter initialization mode (FMI 3.0: start time T)
 *   exit | terminate | reset | free
 *   set NAME VALUE               set a variable by name, VALUE parsed by its declared type
 *   get NAME                     print "value NAME VALUE"
 *   raw get|set TYPE VR [VALUE]  a get or set of one value of TYPE at value reference VR
 *                                (TYPE: Real, Integer, Boolean, String; in FMI 3.0 also
 *                                Float64, Float32, Int8 .. UInt64, Binary, Clock)
 *   step T H                     doStep(T, H)
 *   run T0 H N FILE              N steps of H from T0, every Real/Float64 output written to
 *                                the CSV FILE before the first step and after each one
 *   save FILE                    get the FMU state, serialize it into FILE, free it
 *   restore FILE                 deserialize FILE, set the state, free it
 *   deserialize TEXT             deserialize the bytes of TEXT (the rest of the line)
 *   repeat N COMMAND             COMMAND N times; prints the count of each status
 *
 * Every command prints "COMMAND -> STATUS" (ok, warning, discard, error, fatal); every message
 * of the FMU is printed as "log: MESSAGE".  Exit status 0 when the script ran to its end (the
 * statuses are the output), 2 for a bad script or arguments.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include <fmilib.h>

static const char *STATUS[] = {"ok", "warning", "discard", "error", "fatal", "pending"};

static jm_callbacks *callbacks;
static fmi_import_context_t *context;
static fmi2_import_t *f2;
static fmi3_import_t *f3;
static char dir[4096];

static const char *status_name(int status) {
    return status >= 0 && status <= 5 ? STATUS[status] : "?";
}

static void logger(jm_callbacks *c, jm_string module, jm_log_level_enu_t level, jm_string message) {
    (void)c, (void)module, (void)level;
    printf("log: %s\n", message);
    fflush(stdout);
}

static int usage(const char *what) {
    fprintf(stderr, "fmil_probe: %s\n", what);
    exit(2);
}

static unsigned int vr_of(const char *name, int *type) {
    if (f2) {
        fmi2_import_variable_t *v = fmi2_import_get_variable_by_name(f2, name);
        if (!v) usage("no such variable");
        *type = fmi2_import_get_variable_base_type(v);
        return fmi2_import_get_variable_vr(v);
    }
    fmi3_import_variable_t *v = fmi3_import_get_variable_by_name(f3, name);
    if (!v) usage("no such variable");
    *type = fmi3_import_get_variable_base_type(v);
    return fmi3_import_get_variable_vr(v);
}

/* The FMI type name of a variable's base type. */
static const char *type_name(int type) {
    if (f2) {
        switch (type) {
        case fmi2_base_type_real: return "Real";
        case fmi2_base_type_int: case fmi2_base_type_enum: return "Integer";
        case fmi2_base_type_bool: return "Boolean";
        default: return "String";
        }
    }
    switch (type) {
    case fmi3_base_type_float64: return "Float64";
    case fmi3_base_type_int32: return "Int32";
    case fmi3_base_type_bool: return "Boolean";
    default: return "String";
    }
}

/* A get (value printed) or set of one value of `type` at `vr`; the call's status. */
static int raw(int get, const char *type, unsigned int vr, const char *text) {
    double real = text ? strtod(text, NULL) : 0.0;
    long long integer = text ? strtoll(text, NULL, 10) : 0;
    const char *string = text ? text : "";
    int status;
    char shown[256] = "";
    if (f2) {
        fmi2_value_reference_t r = vr;
        if (!strcmp(type, "Real")) {
            fmi2_real_t x = real;
            status = get ? fmi2_import_get_real(f2, &r, 1, &x) : fmi2_import_set_real(f2, &r, 1, &x);
            snprintf(shown, sizeof shown, "%.17g", x);
        } else if (!strcmp(type, "Integer")) {
            fmi2_integer_t x = (fmi2_integer_t)integer;
            status = get ? fmi2_import_get_integer(f2, &r, 1, &x) : fmi2_import_set_integer(f2, &r, 1, &x);
            snprintf(shown, sizeof shown, "%d", x);
        } else if (!strcmp(type, "Boolean")) {
            fmi2_boolean_t x = (fmi2_boolean_t)integer;
            status = get ? fmi2_import_get_boolean(f2, &r, 1, &x) : fmi2_import_set_boolean(f2, &r, 1, &x);
            snprintf(shown, sizeof shown, "%d", x);
        } else if (!strcmp(type, "String")) {
            fmi2_string_t x = string;
            status = get ? fmi2_import_get_string(f2, &r, 1, &x) : fmi2_import_set_string(f2, &r, 1, &x);
            snprintf(shown, sizeof shown, "%s", x ? x : "(null)");
        } else {
            usage("unknown FMI 2.0 type");
            return 0;
        }
    } else {
        fmi3_value_reference_t r = vr;
#define NUMERIC3(T, ctype, suffix, fmt)                                                      \
        if (!strcmp(type, #T)) {                                                             \
            ctype x = (ctype)(strchr(fmt, 'g') ? real : integer);                            \
            status = get ? fmi3_import_get_##suffix(f3, &r, 1, &x, 1)                        \
                         : fmi3_import_set_##suffix(f3, &r, 1, &x, 1);                       \
            snprintf(shown, sizeof shown, fmt, x);                                           \
        } else
        NUMERIC3(Float64, fmi3_float64_t, float64, "%.17g")
        NUMERIC3(Float32, fmi3_float32_t, float32, "%.9g")
        NUMERIC3(Int8, fmi3_int8_t, int8, "%d")
        NUMERIC3(UInt8, fmi3_uint8_t, uint8, "%u")
        NUMERIC3(Int16, fmi3_int16_t, int16, "%d")
        NUMERIC3(UInt16, fmi3_uint16_t, uint16, "%u")
        NUMERIC3(Int32, fmi3_int32_t, int32, "%d")
        NUMERIC3(UInt32, fmi3_uint32_t, uint32, "%u")
        NUMERIC3(Int64, fmi3_int64_t, int64, "%ld")
        NUMERIC3(UInt64, fmi3_uint64_t, uint64, "%lu")
        if (!strcmp(type, "Boolean")) {
            fmi3_boolean_t x = integer != 0;
            status = get ? fmi3_import_get_boolean(f3, &r, 1, &x, 1) : fmi3_import_set_boolean(f3, &r, 1, &x, 1);
            snprintf(shown, sizeof shown, "%d", x);
        } else if (!strcmp(type, "String")) {
            fmi3_string_t x = string;
            status = get ? fmi3_import_get_string(f3, &r, 1, &x, 1) : fmi3_import_set_string(f3, &r, 1, &x, 1);
            snprintf(shown, sizeof shown, "%s", x ? x : "(null)");
        } else if (!strcmp(type, "Binary")) {
            fmi3_binary_t x = (fmi3_binary_t)string;
            size_t size = strlen(string);
            status = get ? fmi3_import_get_binary(f3, &r, 1, &size, &x, 1)
                         : fmi3_import_set_binary(f3, &r, 1, &size, &x, 1);
        } else if (!strcmp(type, "Clock")) {
            fmi3_clock_t x = integer != 0;
            status = get ? fmi3_import_get_clock(f3, &r, 1, &x) : fmi3_import_set_clock(f3, &r, 1, &x);
        } else {
            usage("unknown FMI 3.0 type");
            return 0;
        }
    }
    if (get && status <= 1) printf("value %u %s\n", vr, shown);
    return status;
}

static int do_step(double t, double h) {
    if (f2) return fmi2_import_do_step(f2, t, h, fmi2_true);
    fmi3_boolean_t event = 0, terminate = 0, early = 0;
    fmi3_float64_t last = 0.0;
    return fmi3_import_do_step(f3, t, h, fmi3_true, &event, &terminate, &early, &last);
}

/* N steps from t0, every Real/Float64 output to `path` before the first step and after each. */
static int run(double t0, double h, long n, const char *path) {
    FILE *csv = fopen(path, "w");
    if (!csv) usage("cannot write the CSV file");
    unsigned int vr[128];
    const char *names[128];
    size_t count = 0;
    if (f2) {
        fmi2_import_variable_list_t *vars = fmi2_import_get_variable_list(f2, 0);
        for (size_t i = 0; i < fmi2_import_get_variable_list_size(vars) && count < 128; i++) {
            fmi2_import_variable_t *v = fmi2_import_get_variable(vars, i);
            if (fmi2_import_get_causality(v) == fmi2_causality_enu_output
                && fmi2_import_get_variable_base_type(v) == fmi2_base_type_real) {
                vr[count] = fmi2_import_get_variable_vr(v);
                names[count++] = fmi2_import_get_variable_name(v);
            }
        }
    } else {
        fmi3_import_variable_list_t *vars = fmi3_import_get_variable_list(f3, 0);
        for (size_t i = 0; i < fmi3_import_get_variable_list_size(vars) && count < 128; i++) {
            fmi3_import_variable_t *v = fmi3_import_get_variable(vars, i);
            if (fmi3_import_get_variable_causality(v) == fmi3_causality_enu_output
                && fmi3_import_get_variable_base_type(v) == fmi3_base_type_float64) {
                vr[count] = fmi3_import_get_variable_vr(v);
                names[count++] = fmi3_import_get_variable_name(v);
            }
        }
    }
    fprintf(csv, "time");
    for (size_t j = 0; j < count; j++) fprintf(csv, ",%s", names[j]);
    fprintf(csv, "\n");
    int worst = 0;
    for (long k = 0; k <= n; k++) {
        double t = t0 + k * h, out[128];
        int status = f2 ? fmi2_import_get_real(f2, vr, count, out)
                        : fmi3_import_get_float64(f3, vr, count, out, count);
        if (status > worst) worst = status;
        fprintf(csv, "%.17g", t);
        for (size_t j = 0; j < count; j++) fprintf(csv, ",%.17g", out[j]);
        fprintf(csv, "\n");
        if (k == n || status > 1) break;
        status = do_step(t, h);
        if (status > worst) worst = status;
        if (status > 1) break;
    }
    fclose(csv);
    return worst;
}

static int save(const char *path) {
    int status;
    size_t size = 0;
    unsigned char *bytes = NULL;
    if (f2) {
        fmi2_FMU_state_t state = NULL;
        if ((status = fmi2_import_get_fmu_state(f2, &state)) > 1) return status;
        if ((status = fmi2_import_serialized_fmu_state_size(f2, state, &size)) > 1) return status;
        bytes = malloc(size ? size : 1);
        status = fmi2_import_serialize_fmu_state(f2, state, (fmi2_byte_t *)bytes, size);
        fmi2_import_free_fmu_state(f2, &state);
    } else {
        fmi3_FMU_state_t state = NULL;
        if ((status = fmi3_import_get_fmu_state(f3, &state)) > 1) return status;
        if ((status = fmi3_import_serialized_fmu_state_size(f3, state, &size)) > 1) return status;
        bytes = malloc(size ? size : 1);
        status = fmi3_import_serialize_fmu_state(f3, state, (fmi3_byte_t *)bytes, size);
        fmi3_import_free_fmu_state(f3, &state);
    }
    FILE *f = fopen(path, "wb");
    if (!f || fwrite(bytes, 1, size, f) != size) usage("cannot write the state file");
    fclose(f);
    free(bytes);
    return status;
}

/* Deserialize `size` bytes; with `set`, set the state (and free it) if that succeeded. */
static int deserialize(const unsigned char *bytes, size_t size, int set) {
    int status;
    if (f2) {
        fmi2_FMU_state_t state = NULL;
        status = fmi2_import_de_serialize_fmu_state(f2, (const fmi2_byte_t *)bytes, size, &state);
        if (status <= 1 && set) status = fmi2_import_set_fmu_state(f2, state);
        if (state) fmi2_import_free_fmu_state(f2, &state);
    } else {
        fmi3_FMU_state_t state = NULL;
        status = fmi3_import_de_serialize_fmu_state(f3, (const fmi3_byte_t *)bytes, size, &state);
        if (status <= 1 && set) status = fmi3_import_set_fmu_state(f3, state);
        if (state) fmi3_import_free_fmu_state(f3, &state);
    }
    return status;
}

static int restore(const char *path) {
    FILE *f = fopen(path, "rb");
    if (!f) usage("cannot read the state file");
    fseek(f, 0, SEEK_END);
    long size = ftell(f);
    fseek(f, 0, SEEK_SET);
    unsigned char *bytes = malloc(size > 0 ? (size_t)size : 1);
    if (fread(bytes, 1, (size_t)size, f) != (size_t)size) usage("cannot read the state file");
    fclose(f);
    int status = deserialize(bytes, (size_t)size, 1);
    free(bytes);
    return status;
}

static int instantiate(int logging) {
    if (f2) {
        char location[4200];
        snprintf(location, sizeof location, "file://%s/resources", dir);
        if (fmi2_import_instantiate(f2, "probe", fmi2_cosimulation, location, fmi2_false) != jm_status_success)
            return 3;
        return fmi2_import_set_debug_logging(f2, logging, 0, NULL);
    }
    char resources[4200];
    snprintf(resources, sizeof resources, "%s/resources/", dir);
    if (fmi3_import_instantiate_co_simulation(f3, "probe", resources, fmi3_false, logging, fmi3_false,
                                              fmi3_false, NULL, 0, NULL) != jm_status_success)
        return 3;
    return 0;
}

/* Run one command (words in `argv`, the rest of the line in `rest`); returns its status. */
static int command(int argc, char **argv, const char *rest) {
    const char *c = argv[0];
#define NEED(n) if (argc < (n)) usage("missing argument")
    if (!strcmp(c, "instantiate")) { NEED(2); return instantiate(atoi(argv[1])); }
    if (!strcmp(c, "setup")) {
        NEED(2);
        return f2 ? fmi2_import_setup_experiment(f2, 0, 0.0, strtod(argv[1], NULL), 0, 0.0) : 0;
    }
    if (!strcmp(c, "enter")) {
        NEED(2);
        return f2 ? fmi2_import_enter_initialization_mode(f2)
                  : fmi3_import_enter_initialization_mode(f3, 0, 0.0, strtod(argv[1], NULL), 0, 0.0);
    }
    if (!strcmp(c, "exit")) return f2 ? fmi2_import_exit_initialization_mode(f2) : fmi3_import_exit_initialization_mode(f3);
    if (!strcmp(c, "terminate")) return f2 ? fmi2_import_terminate(f2) : fmi3_import_terminate(f3);
    if (!strcmp(c, "reset")) return f2 ? fmi2_import_reset(f2) : fmi3_import_reset(f3);
    if (!strcmp(c, "free")) {
        if (f2) fmi2_import_free_instance(f2); else fmi3_import_free_instance(f3);
        return 0;
    }
    if (!strcmp(c, "set") || !strcmp(c, "get")) {
        NEED(2 + (c[0] == 's'));
        int type;
        unsigned int vr = vr_of(argv[1], &type);
        return raw(c[0] == 'g', type_name(type), vr, c[0] == 's' ? argv[2] : NULL);
    }
    if (!strcmp(c, "raw")) {
        NEED(4);
        return raw(!strcmp(argv[1], "get"), argv[2], (unsigned int)strtoul(argv[3], NULL, 10),
                   argc > 4 ? argv[4] : NULL);
    }
    if (!strcmp(c, "step")) { NEED(3); return do_step(strtod(argv[1], NULL), strtod(argv[2], NULL)); }
    if (!strcmp(c, "run")) {
        NEED(5);
        return run(strtod(argv[1], NULL), strtod(argv[2], NULL), atol(argv[3]), argv[4]);
    }
    if (!strcmp(c, "save")) { NEED(2); return save(argv[1]); }
    if (!strcmp(c, "restore")) { NEED(2); return restore(argv[1]); }
    if (!strcmp(c, "deserialize")) {
        return deserialize((const unsigned char *)rest, strlen(rest), 0);
    }
    usage("unknown command");
    return 0;
}

int main(int argc, char **argv) {
    if (argc != 2) usage("usage: fmil_probe FMU.fmu < SCRIPT");
    callbacks = jm_get_default_callbacks();
    callbacks->logger = logger;
    callbacks->log_level = jm_log_level_info;  /* the FMU's messages; not FMIL's own chatter */
    context = fmi_import_allocate_context(callbacks);
    char tmp_root[] = "/tmp/fmil_probe_XXXXXX";
    if (!mkdtemp(tmp_root)) usage("mkdtemp failed");
    snprintf(dir, sizeof dir, "%s", tmp_root);
    fmi_version_enu_t version = fmi_import_get_fmi_version(context, argv[1], dir);
    if (version == fmi_version_2_0_enu) {
        f2 = fmi2_import_parse_xml(context, dir, NULL);
        if (!f2 || fmi2_import_create_dllfmu(f2, fmi2_fmu_kind_cs, NULL) != jm_status_success)
            usage("cannot load the FMI 2.0 FMU");
    } else if (version == fmi_version_3_0_enu) {
        f3 = fmi3_import_parse_xml(context, dir, NULL);
        if (!f3 || fmi3_import_create_dllfmu(f3, fmi3_fmu_kind_cs, NULL, NULL) != jm_status_success)
            usage("cannot load the FMI 3.0 FMU");
    } else {
        usage("neither FMI 2.0 nor FMI 3.0");
    }
    char line[8192];
    while (fgets(line, sizeof line, stdin)) {
        line[strcspn(line, "\r\n")] = '\0';
        if (!line[0] || line[0] == '#') continue;
        char copy[8192], *words[16] = {NULL};
        snprintf(copy, sizeof copy, "%s", line);
        int n = 0;
        for (char *w = strtok(copy, " "); w && n < 16; w = strtok(NULL, " ")) words[n++] = w;
        int repeat = 1, first = 0;
        if (!strcmp(words[0], "repeat")) {
            if (n < 3) usage("repeat N COMMAND");
            repeat = atoi(words[1]);
            first = 2;
        }
        const char *rest = line;  /* the text after the command word, for deserialize */
        for (int skip = 0; skip <= first && *rest; skip++) {
            rest += strcspn(rest, " ");
            rest += strspn(rest, " ");
        }
        int counts[6] = {0}, status = 0;
        for (int i = 0; i < repeat; i++) {
            status = command(n - first, words + first, rest);
            if (status >= 0 && status <= 5) counts[status]++;
            fflush(stdout);
        }
        if (repeat > 1)
            printf("%s -> ok=%d warning=%d discard=%d error=%d fatal=%d\n", line, counts[0],
                   counts[1], counts[2], counts[3], counts[4]);
        else
            printf("%s -> %s\n", line, status_name(status));
        fflush(stdout);
    }
    if (f2) { fmi2_import_destroy_dllfmu(f2); fmi2_import_free(f2); }
    if (f3) { fmi3_import_destroy_dllfmu(f3); fmi3_import_free(f3); }
    fmi_import_free_context(context);
    char cleanup[4200];
    snprintf(cleanup, sizeof cleanup, "rm -rf '%s'", tmp_root);
    if (system(cleanup) != 0) fprintf(stderr, "fmil_probe: could not remove %s\n", tmp_root);
    return 0;
}
