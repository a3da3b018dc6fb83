/*
 * A native FMI host on FMI Library (FMIL): runs the project's closed loop of command, controller
 * and plant FMUs (FMI 2.0 or 3.0, each unit its own) the way cosim/master.py does in Gauss-Seidel
 * order, and writes every Real/Float64 output at every communication point to a CSV file.
 *
 *   fmil_loop OUT.csv [START:]STOP STEP COMMAND.fmu CONTROLLER.fmu PLANT.fmu [unit.name=value ...]
 *
 * The run goes from START (default 0) to STOP [s], the communication points are START + k STEP.
 * unit is command, controller or plant; a value is parsed by the variable's declared type.
 * At t_k: read plant and command outputs, set the controller's phi, p, r, read the controller's
 * outputs, set the plant's delta_a, record, then doStep(t_k, h) for command, controller, plant.
 * The same exchange is done once in initialization mode.  Exit status 0 on success, 1 if an FMI
 * call failed (with the FMU's log on stderr), 2 for bad arguments.
 */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#include <fmilib.h>

#define MAX_OUTPUTS 64

typedef struct {
    const char *role;
    fmi_version_enu_t version;
    fmi2_import_t *f2;
    fmi3_import_t *f3;
    char dir[4096];
    size_t n_out;
    unsigned int out_vr[MAX_OUTPUTS];
    const char *out_name[MAX_OUTPUTS];
    double out[MAX_OUTPUTS];
} Unit;

static jm_callbacks *callbacks;
static fmi_import_context_t *context;
static double start;  /* the run's start time [s] */

static int failed(const Unit *u, const char *call, int status) {
    if (status <= 1) return 0;  /* OK or Warning, the same numbers in FMI 2.0 and 3.0 */
    fprintf(stderr, "fmil_loop: %s %s returned status %d\n", u->role, call, status);
    return 1;
}

static int load(Unit *u, const char *role, const char *fmu, const char *tmp_root) {
    u->role = role;
    snprintf(u->dir, sizeof u->dir, "%s/%s", tmp_root, role);
    if (mkdir(u->dir, 0700) != 0) { perror(u->dir); return 1; }
    u->version = fmi_import_get_fmi_version(context, fmu, u->dir);
    if (u->version == fmi_version_2_0_enu) {
        u->f2 = fmi2_import_parse_xml(context, u->dir, NULL);
        if (!u->f2 || fmi2_import_create_dllfmu(u->f2, fmi2_fmu_kind_cs, NULL) != jm_status_success) {
            fprintf(stderr, "fmil_loop: %s: cannot load %s: %s\n", role, fmu, jm_get_last_error(callbacks));
            return 1;
        }
        char location[4200];
        snprintf(location, sizeof location, "file://%s/resources", u->dir);
        if (fmi2_import_instantiate(u->f2, role, fmi2_cosimulation, location, fmi2_false) != jm_status_success) {
            fprintf(stderr, "fmil_loop: %s: fmi2Instantiate failed\n", role);
            return 1;
        }
        fmi2_import_variable_list_t *vars = fmi2_import_get_variable_list(u->f2, 0);
        for (size_t i = 0; i < fmi2_import_get_variable_list_size(vars) && u->n_out < MAX_OUTPUTS; i++) {
            fmi2_import_variable_t *v = fmi2_import_get_variable(vars, i);
            if (fmi2_import_get_causality(v) == fmi2_causality_enu_output
                && fmi2_import_get_variable_base_type(v) == fmi2_base_type_real) {
                u->out_vr[u->n_out] = fmi2_import_get_variable_vr(v);
                u->out_name[u->n_out++] = fmi2_import_get_variable_name(v);
            }
        }
        return failed(u, "fmi2SetupExperiment", fmi2_import_setup_experiment(u->f2, 0, 0.0, start, 0, 0.0));
    }
    if (u->version == fmi_version_3_0_enu) {
        u->f3 = fmi3_import_parse_xml(context, u->dir, NULL);
        if (!u->f3 || fmi3_import_create_dllfmu(u->f3, fmi3_fmu_kind_cs, NULL, NULL) != jm_status_success) {
            fprintf(stderr, "fmil_loop: %s: cannot load %s: %s\n", role, fmu, jm_get_last_error(callbacks));
            return 1;
        }
        char resources[4200];
        snprintf(resources, sizeof resources, "%s/resources/", u->dir);
        if (fmi3_import_instantiate_co_simulation(u->f3, role, resources, fmi3_false, fmi3_true, fmi3_false,
                                                  fmi3_false, NULL, 0, NULL) != jm_status_success) {
            fprintf(stderr, "fmil_loop: %s: fmi3InstantiateCoSimulation failed\n", role);
            return 1;
        }
        fmi3_import_variable_list_t *vars = fmi3_import_get_variable_list(u->f3, 0);
        for (size_t i = 0; i < fmi3_import_get_variable_list_size(vars) && u->n_out < MAX_OUTPUTS; i++) {
            fmi3_import_variable_t *v = fmi3_import_get_variable(vars, i);
            if (fmi3_import_get_variable_causality(v) == fmi3_causality_enu_output
                && fmi3_import_get_variable_base_type(v) == fmi3_base_type_float64) {
                u->out_vr[u->n_out] = fmi3_import_get_variable_vr(v);
                u->out_name[u->n_out++] = fmi3_import_get_variable_name(v);
            }
        }
        return 0;
    }
    fprintf(stderr, "fmil_loop: %s: %s is neither FMI 2.0 nor FMI 3.0\n", role, fmu);
    return 1;
}

/* Set a parameter from text, by the variable's declared type. */
static int set_text(Unit *u, const char *name, const char *text) {
    if (u->f2) {
        fmi2_import_variable_t *v = fmi2_import_get_variable_by_name(u->f2, name);
        if (!v) { fprintf(stderr, "fmil_loop: %s has no variable %s\n", u->role, name); return 2; }
        fmi2_value_reference_t vr = fmi2_import_get_variable_vr(v);
        switch (fmi2_import_get_variable_base_type(v)) {
        case fmi2_base_type_real: { double x = strtod(text, NULL); return failed(u, "fmi2SetReal", fmi2_import_set_real(u->f2, &vr, 1, &x)); }
        case fmi2_base_type_int: case fmi2_base_type_enum: { int x = atoi(text); return failed(u, "fmi2SetInteger", fmi2_import_set_integer(u->f2, &vr, 1, &x)); }
        case fmi2_base_type_str: return failed(u, "fmi2SetString", fmi2_import_set_string(u->f2, &vr, 1, &text));
        default: fprintf(stderr, "fmil_loop: %s.%s: type not supported\n", u->role, name); return 2;
        }
    }
    fmi3_import_variable_t *v = fmi3_import_get_variable_by_name(u->f3, name);
    if (!v) { fprintf(stderr, "fmil_loop: %s has no variable %s\n", u->role, name); return 2; }
    fmi3_value_reference_t vr = fmi3_import_get_variable_vr(v);
    switch (fmi3_import_get_variable_base_type(v)) {
    case fmi3_base_type_float64: { double x = strtod(text, NULL); return failed(u, "fmi3SetFloat64", fmi3_import_set_float64(u->f3, &vr, 1, &x, 1)); }
    case fmi3_base_type_int32: { int x = atoi(text); return failed(u, "fmi3SetInt32", fmi3_import_set_int32(u->f3, &vr, 1, &x, 1)); }
    case fmi3_base_type_str: return failed(u, "fmi3SetString", fmi3_import_set_string(u->f3, &vr, 1, &text, 1));
    default: fprintf(stderr, "fmil_loop: %s.%s: type not supported\n", u->role, name); return 2;
    }
}

static unsigned int vr_of(const Unit *u, const char *name) {
    return u->f2 ? fmi2_import_get_variable_vr(fmi2_import_get_variable_by_name(u->f2, name))
                 : fmi3_import_get_variable_vr(fmi3_import_get_variable_by_name(u->f3, name));
}

static int read_outputs(Unit *u) {
    return u->f2 ? failed(u, "fmi2GetReal", fmi2_import_get_real(u->f2, u->out_vr, u->n_out, u->out))
                 : failed(u, "fmi3GetFloat64", fmi3_import_get_float64(u->f3, u->out_vr, u->n_out, u->out, u->n_out));
}

static int set_reals(Unit *u, const unsigned int *vr, size_t n, const double *x) {
    return u->f2 ? failed(u, "fmi2SetReal", fmi2_import_set_real(u->f2, vr, n, x))
                 : failed(u, "fmi3SetFloat64", fmi3_import_set_float64(u->f3, vr, n, x, n));
}

static double output(const Unit *u, const char *name) {
    for (size_t i = 0; i < u->n_out; i++) if (!strcmp(u->out_name[i], name)) return u->out[i];
    fprintf(stderr, "fmil_loop: %s has no output %s\n", u->role, name);
    exit(2);
}

/* The Gauss-Seidel exchange of cosim/system.py's loop (order command, controller, plant). */
static int exchange(Unit *command, Unit *controller, Unit *plant, const unsigned int *ctl_in,
                    unsigned int plant_in) {
    if (read_outputs(plant) || read_outputs(command)) return 1;
    double x[3] = {output(plant, "phi"), output(plant, "p"), output(command, "r")};
    if (set_reals(controller, ctl_in, 3, x) || read_outputs(controller)) return 1;
    double u = output(controller, "delta_a");
    return set_reals(plant, &plant_in, 1, &u);
}

static int do_step(Unit *u, double t, double h) {
    if (u->f2) return failed(u, "fmi2DoStep", fmi2_import_do_step(u->f2, t, h, fmi2_true));
    fmi3_boolean_t event = 0, terminate = 0, early = 0;
    fmi3_float64_t last = 0.0;
    return failed(u, "fmi3DoStep", fmi3_import_do_step(u->f3, t, h, fmi3_true, &event, &terminate, &early, &last));
}

static void release(Unit *u) {
    if (u->f2) {
        fmi2_import_terminate(u->f2);
        fmi2_import_free_instance(u->f2);
        fmi2_import_destroy_dllfmu(u->f2);
        fmi2_import_free(u->f2);
    } else if (u->f3) {
        fmi3_import_terminate(u->f3);
        fmi3_import_free_instance(u->f3);
        fmi3_import_destroy_dllfmu(u->f3);
        fmi3_import_free(u->f3);
    }
}

int main(int argc, char **argv) {
    if (argc < 7) {
        fprintf(stderr, "usage: fmil_loop OUT.csv [START:]STOP STEP COMMAND.fmu CONTROLLER.fmu PLANT.fmu [unit.name=value ...]\n");
        return 2;
    }
    char *colon = strchr(argv[2], ':');
    start = colon ? strtod(argv[2], NULL) : 0.0;
    double stop = strtod(colon ? colon + 1 : argv[2], NULL), h = strtod(argv[3], NULL);
    long n_steps = (long)((stop - start) / h + 0.5);
    callbacks = jm_get_default_callbacks();
    callbacks->log_level = jm_log_level_warning;
    context = fmi_import_allocate_context(callbacks);
    char tmp_root[] = "/tmp/fmil_loop_XXXXXX";
    if (!mkdtemp(tmp_root)) { perror("mkdtemp"); return 1; }
    Unit units[3] = {{0}};
    Unit *command = &units[0], *controller = &units[1], *plant = &units[2];
    const char *roles[3] = {"command", "controller", "plant"};
    int rc = 0;
    for (int i = 0; i < 3 && !rc; i++) rc = load(&units[i], roles[i], argv[4 + i], tmp_root);
    for (int a = 7; a < argc && !rc; a++) {
        char *dot = strchr(argv[a], '.'), *eq = strchr(argv[a], '=');
        if (!dot || !eq || eq < dot) { fprintf(stderr, "fmil_loop: bad assignment %s\n", argv[a]); rc = 2; break; }
        *dot = *eq = '\0';
        Unit *u = NULL;
        for (int i = 0; i < 3; i++) if (!strcmp(argv[a], roles[i])) u = &units[i];
        if (!u) { fprintf(stderr, "fmil_loop: unknown unit %s\n", argv[a]); rc = 2; break; }
        rc = set_text(u, dot + 1, eq + 1);
    }
    FILE *csv = rc ? NULL : fopen(argv[1], "w");
    if (!rc && !csv) { perror(argv[1]); rc = 1; }
    unsigned int ctl_in[3] = {0, 0, 0}, plant_in = 0;
    if (!rc) {
        ctl_in[0] = vr_of(controller, "phi");
        ctl_in[1] = vr_of(controller, "p");
        ctl_in[2] = vr_of(controller, "r");
        plant_in = vr_of(plant, "delta_a");
        for (int i = 0; i < 3 && !rc; i++)
            rc = units[i].f2 ? failed(&units[i], "fmi2EnterInitializationMode", fmi2_import_enter_initialization_mode(units[i].f2))
                             : failed(&units[i], "fmi3EnterInitializationMode", fmi3_import_enter_initialization_mode(units[i].f3, 0, 0.0, start, 0, 0.0));
    }
    if (!rc) rc = exchange(command, controller, plant, ctl_in, plant_in);
    for (int i = 0; i < 3 && !rc; i++)
        rc = units[i].f2 ? failed(&units[i], "fmi2ExitInitializationMode", fmi2_import_exit_initialization_mode(units[i].f2))
                         : failed(&units[i], "fmi3ExitInitializationMode", fmi3_import_exit_initialization_mode(units[i].f3));
    if (!rc) {
        fprintf(csv, "time");
        for (int i = 0; i < 3; i++)
            for (size_t j = 0; j < units[i].n_out; j++) fprintf(csv, ",%s.%s", roles[i], units[i].out_name[j]);
        fprintf(csv, "\n");
    }
    for (long k = 0; k <= n_steps && !rc; k++) {
        double t = start + k * h;
        rc = exchange(command, controller, plant, ctl_in, plant_in);
        if (rc) break;
        fprintf(csv, "%.17g", t);
        for (int i = 0; i < 3; i++)
            for (size_t j = 0; j < units[i].n_out; j++) fprintf(csv, ",%.17g", units[i].out[j]);
        fprintf(csv, "\n");
        if (k == n_steps) break;
        for (int i = 0; i < 3 && !rc; i++) rc = do_step(&units[i], t, h);
    }
    if (csv) fclose(csv);
    for (int i = 0; i < 3; i++) release(&units[i]);
    fmi_import_free_context(context);
    char cleanup[4200];
    snprintf(cleanup, sizeof cleanup, "rm -rf '%s'", tmp_root);
    if (system(cleanup) != 0) fprintf(stderr, "fmil_loop: could not remove %s\n", tmp_root);
    return rc;
}
