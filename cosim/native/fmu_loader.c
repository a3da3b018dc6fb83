/*
 * Native loader of a pythonfmu / pythonfmu3 FMU: the FMU's binary as a native FMI host sees it.
 *
 * pythonfmu's binary (renamed libpythonfmu-export.so, beside this one) embeds CPython but links no
 * libpython, so a host without Python cannot dlopen it, and its teardown releases a static
 * shared_ptr twice at process exit (the static destructor, then an __attribute__((destructor))
 * that resets the same object): a use-after-free that aborts hosts now and then.  It also turns
 * a Python exception in any call into Fatal and then keeps using the Python object it released,
 * and several of pythonfmu3's functions throw C++ exceptions out of a C function (the host
 * aborts).  This library is the FMU's binary instead.  It links only libc and:
 *
 *   1. on the first fmi*Instantiate* finds a Python (see find_python below), unless the host
 *      already runs one, and starts it: libpython is opened RTLD_GLOBAL | RTLD_NODELETE (numpy's
 *      extension modules and the wrapped binary resolve their Python symbols there; it is never
 *      unloaded) and initialised without signal handlers.  Python is never finalised, so
 *      pythonfmu never calls Py_Finalize.  Any failure makes fmi*Instantiate* return NULL with a
 *      message through the host's logger that names what is missing and how to point the FMU
 *      at a Python; nothing is started that could abort the host;
 *      Before that, fmi*Instantiate* checks the host's arguments, which pythonfmu crashes,
 *      aborts or hangs on: the instance name (not NULL, UTF-8), the GUID / instantiationToken
 *      (this FMU's, from resources/instantiation-token.txt), the resource location (a file URI
 *      decoded in full, or an FMI 3.0 path: an existing folder with this FMU's token).  pythonfmu
 *      decodes only "%20", so a folder whose path holds "%20" reaches it through a symbolic link
 *      in a temporary folder of ours (removed with the instance).  Once Python runs, the FMU's
 *      module is imported first: a missing package is an error naming it, the interpreter and
 *      SDMRAC_FMU_PYTHON (pythonfmu would log Fatal; pythonfmu3 hangs with the GIL held), and a
 *      Fatal message of the wrapped instantiate reaches the host as Error;
 *   2. opens the wrapped binary RTLD_LOCAL and implements every FMI function (fmi2_functions.c,
 *      fmi3_functions.c): a call the FMU can serve goes to the wrapped binary, one it cannot
 *      (a variable type or interface it does not have) is refused here with Error and a
 *      message, as are a handle that is not a live instance of this FMU, null arrays, strings
 *      that are not UTF-8 (pythonfmu's conversion would be Fatal) and the value reference
 *      START_TIME_VR, which is the loader's own: through it the loader passes the FMI 3.0
 *      start time and reads the FMU's time for lastSuccessfulTime;
 *   3. gives the wrapped binary its own logger, with debug logging always on: it counts the
 *      messages of status Error or Fatal, and passes every message on to the host's logger as
 *      the host asked (Error and Fatal always; the others only with logging on and in one of
 *      the categories the host chose, if it chose any).  A call during which the FMU logged an
 *      error returns Error: the Python side refuses bad calls by logging an error and
 *      returning normally (an exception would be Fatal), so every refusal reaches the host as
 *      a status (pythonfmu itself can only return OK, Discard or Fatal);
 *   4. calls the wrapped binary's finalizePythonInterpreter() after the last instance is freed,
 *      and from an atexit handler registered after the binary was opened (so it runs before the
 *      binary's static destructors): its shared_ptr is then empty when they run.
 *
 * Which Python: the host's own if Py_IsInitialized is already in the process and says so; else
 * the executable named by the environment variable SDMRAC_FMU_PYTHON if it is set (and only it);
 * else the interpreter that built the FMU (resources/python-interpreter.txt), then python3 on
 * PATH.  A candidate is first run as a subprocess that reports its libpython and imports numpy
 * and scipy, so a missing package or a broken installation (a wrong PYTHONHOME, say) is found
 * in a child process, never in the host's.  The environment is not changed.
 *
 * Built by cosim/native_loader.py with -DFMI_MAJOR=2 or 3 and -DSTART_TIME_VR=... (the value
 * reference through which the FMI 3.0 start time reaches the Python side, see
 * fmu_common/host_protocol.py) for x86-64 Linux.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <fcntl.h>
#include <limits.h>
#include <math.h>
#include <poll.h>
#include <pthread.h>
#include <signal.h>
#include <spawn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>
#include <wchar.h>

#if !defined(__x86_64__) || !defined(__linux__)
#error "pythonfmu ships its Linux binary for x86-64 only: build the loader for x86-64 Linux"
#endif

#ifndef START_TIME_VR
#error "define START_TIME_VR (fmu_common.host_protocol.START_TIME_VR)"
#endif
#if FMI_MAJOR == 2
#include "fmi2Functions.h"
#elif FMI_MAJOR == 3
#include "fmi3Functions.h"
#else
#error "define FMI_MAJOR as 2 or 3"
#endif

#define EXPORT __attribute__((visibility("default")))
#define ENV_PYTHON "SDMRAC_FMU_PYTHON"
#define WRAPPED "libpythonfmu-export.so"
#define RECORDED "python-interpreter.txt"
#define TOKEN "instantiation-token.txt"   /* the FMU's GUID / instantiationToken, one line */
#define PROBE_SECONDS 120
#define MESSAGE_SIZE 4096

extern char **environ;

/* FMI 2.0 and 3.0 number the statuses alike. */
enum { OK = 0, WARNING = 1, DISCARD = 2, ERROR = 3, FATAL = 4 };

/* ---- state of the loader ---------------------------------------------------------------- */

static pthread_mutex_t lock = PTHREAD_MUTEX_INITIALIZER;
static void *wrapped;                      /* handle of the wrapped binary, once loaded */
static void (*finalize_wrapped)(void);     /* its finalizePythonInterpreter() */
static long live_instances;
static char python_used[MESSAGE_SIZE];     /* the Python this library started, for the log */
static void *python_symbols;               /* where Python's C API is: libpython or the host */

typedef struct { char *text; size_t size, used; } Message;

static void say(Message *m, const char *format, ...) __attribute__((format(printf, 2, 3)));
static void say(Message *m, const char *format, ...) {
    if (m->used >= m->size) return;
    va_list args;
    va_start(args, format);
    int n = vsnprintf(m->text + m->used, m->size - m->used, format, args);
    va_end(args);
    if (n > 0) m->used += (size_t)n < m->size - m->used ? (size_t)n : m->size - m->used - 1;
}

/* The folder of this library: binaries/<platform>/ of the unpacked FMU. */
static int own_folder(char *folder, size_t size) {
    Dl_info info;
    if (!dladdr((void *)own_folder, &info) || !info.dli_fname) return -1;
    char *path = realpath(info.dli_fname, NULL);
    if (!path) return -1;
    char *slash = strrchr(path, '/');
    if (slash) *slash = '\0';
    int ok = snprintf(folder, size, "%s", path) < (int)size;
    free(path);
    return ok ? 0 : -1;
}

/* ---- finding a Python ------------------------------------------------------------------- */

/* Run in the candidate: its real executable, its shared libpython, version, and the imports
 * the FMUs need.  A failed import exits non-zero with the error as the last stderr line. */
static const char PROBE[] =
    "import os, sys, sysconfig\n"
    "v = sysconfig.get_config_var\n"
    "libs = [os.path.join(v('LIBDIR') or '', n) for n in (v('INSTSONAME'), v('LDLIBRARY')) if n]\n"
    "libs = [p for p in libs if '.so' in os.path.basename(p) and os.path.isfile(p)]\n"
    "print(sys.executable)\n"
    "print(libs[0] if libs else '')\n"
    "print('%d.%d.%d' % sys.version_info[:3])\n"
    "import numpy, scipy\n"
    "print('numpy %s, scipy %s' % (numpy.__version__, scipy.__version__))\n";

typedef struct { char executable[PATH_MAX], libpython[PATH_MAX], version[64], packages[256]; } Python;

static void last_line(const char *text, char *out, size_t size) {
    size_t n = strlen(text);
    while (n > 0 && (text[n - 1] == '\n' || text[n - 1] == ' ')) n--;
    size_t start = n;
    while (start > 0 && text[start - 1] != '\n') start--;
    snprintf(out, size, "%.*s", (int)(n - start), text + start);
}

static int read_line(const char **cursor, char *out, size_t size) {
    const char *end = strchr(*cursor, '\n');
    if (!end) return -1;
    snprintf(out, size, "%.*s", (int)(end - *cursor), *cursor);
    *cursor = end + 1;
    return 0;
}

/* Run the probe in `candidate`; on success fill `py`, else describe the failure in `why`. */
static int probe(const char *candidate, Python *py, char *why, size_t why_size) {
    int out[2], err[2];
    if (pipe2(out, O_CLOEXEC) || pipe2(err, O_CLOEXEC)) {
        snprintf(why, why_size, "cannot create a pipe (%s)", strerror(errno));
        return -1;
    }
    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    posix_spawn_file_actions_adddup2(&actions, out[1], 1);
    posix_spawn_file_actions_adddup2(&actions, err[1], 2);
    posix_spawn_file_actions_addopen(&actions, 0, "/dev/null", O_RDONLY, 0);
    char *argv[] = {(char *)candidate, "-c", (char *)PROBE, NULL};
    pid_t pid;
    int spawned = strchr(candidate, '/')
        ? posix_spawn(&pid, candidate, &actions, NULL, argv, environ)
        : posix_spawnp(&pid, candidate, &actions, NULL, argv, environ);
    posix_spawn_file_actions_destroy(&actions);
    close(out[1]);
    close(err[1]);
    if (spawned != 0) {
        close(out[0]);
        close(err[0]);
        snprintf(why, why_size, "cannot be started (%s)", strerror(spawned));
        return -1;
    }
    char stdout_text[3 * PATH_MAX + 512] = "", stderr_text[8192] = "";
    size_t n_out = 0, n_err = 0;
    struct pollfd fds[2] = {{out[0], POLLIN, 0}, {err[0], POLLIN, 0}};
    int open_fds = 2, timed_out = 0;
    time_t deadline = time(NULL) + PROBE_SECONDS;
    while (open_fds > 0) {
        int left = (int)(deadline - time(NULL));
        if (left <= 0) { timed_out = 1; break; }
        if (poll(fds, 2, left * 1000) < 0) {
            if (errno == EINTR) continue;
            break;
        }
        for (int i = 0; i < 2; i++) {
            if (fds[i].fd < 0 || !(fds[i].revents & (POLLIN | POLLHUP | POLLERR))) continue;
            char *buffer = i ? stderr_text : stdout_text;
            size_t *used = i ? &n_err : &n_out;
            size_t cap = i ? sizeof stderr_text : sizeof stdout_text;
            char chunk[1024];
            ssize_t got = read(fds[i].fd, chunk, sizeof chunk);
            if (got <= 0) { close(fds[i].fd); fds[i].fd = -1; open_fds--; continue; }
            if (i && *used + (size_t)got >= cap) {      /* keep the end of stderr: the error */
                size_t keep = cap / 2;
                memmove(buffer, buffer + *used - keep, keep);
                *used = keep;
            }
            size_t take = (size_t)got < cap - 1 - *used ? (size_t)got : cap - 1 - *used;
            memcpy(buffer + *used, chunk, take);
            *used += take;
            buffer[*used] = '\0';
        }
    }
    for (int i = 0; i < 2; i++) if (fds[i].fd >= 0) close(fds[i].fd);
    if (timed_out) kill(pid, SIGKILL);
    int status = 0;
    pid_t waited;
    do waited = waitpid(pid, &status, 0); while (waited < 0 && errno == EINTR);
    if (timed_out) {
        snprintf(why, why_size, "did not answer within %d s", PROBE_SECONDS);
        return -1;
    }
    /* A host that ignores SIGCHLD has no exit status to give: judge by the output alone. */
    int exited_ok = waited < 0 || (WIFEXITED(status) && WEXITSTATUS(status) == 0);
    const char *cursor = stdout_text;
    int complete = read_line(&cursor, py->executable, sizeof py->executable) == 0
        && read_line(&cursor, py->libpython, sizeof py->libpython) == 0
        && read_line(&cursor, py->version, sizeof py->version) == 0
        && read_line(&cursor, py->packages, sizeof py->packages) == 0;
    if (!exited_ok || !complete) {
        /* The line that says what went wrong: a fatal error, else the last line (a traceback's). */
        char line[1024];
        const char *fatal = strstr(stderr_text, "Fatal Python error");
        if (fatal) snprintf(line, sizeof line, "%.*s", (int)strcspn(fatal, "\n"), fatal);
        else last_line(stderr_text, line, sizeof line);
        if (!line[0]) snprintf(line, sizeof line, "exit status %d without output: not a working Python",
                               WIFEXITED(status) ? WEXITSTATUS(status) : -1);
        if (strstr(stderr_text, "init_fs_encoding") || strstr(stderr_text, "No module named 'encodings'"))
            snprintf(why, why_size, "does not start: %s (its standard library was not found: is "
                     "PYTHONHOME=%s right?)", line, getenv("PYTHONHOME") ? getenv("PYTHONHOME") : "(unset)");
        else if (strstr(stderr_text, "No module named"))
            snprintf(why, why_size, "lacks a package the FMU needs: %s (install it with "
                     "'%s -m pip install numpy scipy')", line, candidate);
        else
            snprintf(why, why_size, "failed: %s", line);
        return -1;
    }
    if (!py->libpython[0]) {
        snprintf(why, why_size, "(Python %s at %s) has no shared libpython, which a native host "
                 "needs to embed it: use a Python built with --enable-shared", py->version, py->executable);
        return -1;
    }
    return 0;
}

/* The interpreter recorded by the build, or "" if there is none. */
static void recorded_python(const char *folder, char *out, size_t size) {
    char path[PATH_MAX];
    out[0] = '\0';
    if (snprintf(path, sizeof path, "%s/../../resources/" RECORDED, folder) >= (int)sizeof path) return;
    FILE *f = fopen(path, "r");
    if (!f) return;
    if (!fgets(out, (int)size, f)) out[0] = '\0';
    fclose(f);
    out[strcspn(out, "\r\n")] = '\0';
}

/* Choose a Python: fills `py`, or says why none is usable.  Candidates skipped on the way to
 * a usable one are described in `skipped` (logged as a warning). */
static int find_python(const char *folder, Python *py, Message *error, Message *skipped) {
    char why[2048];
    const char *chosen = getenv(ENV_PYTHON);
    if (chosen && chosen[0]) {
        if (probe(chosen, py, why, sizeof why) == 0) return 0;
        say(error, "the Python named by %s=%s %s. Set %s to a Python 3 executable that has "
            "numpy and scipy.", ENV_PYTHON, chosen, why, ENV_PYTHON);
        return -1;
    }
    char recorded[PATH_MAX];
    recorded_python(folder, recorded, sizeof recorded);
    if (recorded[0]) {
        struct stat st;
        if (stat(recorded, &st) != 0)
            snprintf(why, sizeof why, "does not exist on this machine");
        else if (probe(recorded, py, why, sizeof why) == 0)
            return 0;
        say(skipped, "the Python that built the FMU, %s, %s; ", recorded, why);
    }
    if (probe("python3", py, why, sizeof why) == 0) return 0;
    say(error, "no usable Python was found (%s is not set). Tried: %spython3 on PATH %s. "
        "Point the FMU at a Python 3 that has numpy and scipy by setting the environment "
        "variable %s=/path/to/bin/python before starting the host.",
        ENV_PYTHON, skipped->text, why, ENV_PYTHON);
    return -1;
}

/* ---- starting it ------------------------------------------------------------------------ */

static int start_python(const Python *py, Message *m) {
    void *lib = dlopen(py->libpython, RTLD_NOW | RTLD_GLOBAL | RTLD_NODELETE);
    if (!lib) {
        say(m, "cannot load %s (%s)", py->libpython, dlerror());
        return -1;
    }
    void (*set_program_name)(const wchar_t *) = (void (*)(const wchar_t *))dlsym(lib, "Py_SetProgramName");
    void (*initialize)(int) = (void (*)(int))dlsym(lib, "Py_InitializeEx");
    void *(*save_thread)(void) = (void *(*)(void))dlsym(lib, "PyEval_SaveThread");
    int (*is_initialized)(void) = (int (*)(void))dlsym(lib, "Py_IsInitialized");
    if (!set_program_name || !initialize || !save_thread || !is_initialized) {
        say(m, "%s lacks the embedding functions Py_SetProgramName, Py_InitializeEx, "
            "PyEval_SaveThread", py->libpython);
        return -1;
    }
    if (is_initialized()) return 0;  /* the host loaded it privately and started it */
    /* The program name makes Python compute sys.prefix and sys.path from the executable exactly
     * as when it runs (a virtual environment's pyvenv.cfg included); it must outlive Python. */
    static wchar_t program[PATH_MAX];
    if (mbstowcs(program, py->executable, PATH_MAX - 1) == (size_t)-1) {
        say(m, "the path %s cannot be decoded in this locale", py->executable);
        return -1;
    }
    set_program_name(program);
    initialize(0);  /* 0: leave the host's signal handlers alone */
    save_thread();  /* release the GIL: pythonfmu takes it in every call, from any thread */
    return 0;
}

static void release_python_state(void) {
    if (finalize_wrapped) finalize_wrapped();
}

/* ---- Python's C API: a look into an FMU state, and the import check at instantiation ---- */

typedef struct { int (*ensure)(void); void (*release)(int); void *(*get_item)(void *, const char *);
                 const char *(*utf8)(void *); void *(*new_dict)(void);
                 int (*set_item)(void *, const char *, void *); void *(*from_utf8)(const char *);
                 void *(*run)(const char *, int, void *, void *); void (*decref)(void *);
                 void (*clear_error)(void); } PythonApi;
static PythonApi api;

static int find_api(Message *m) {
#define API(field, name) api.field = (__typeof__(api.field))dlsym(python_symbols, name)
    API(ensure, "PyGILState_Ensure"); API(release, "PyGILState_Release");
    API(get_item, "PyDict_GetItemString"); API(utf8, "PyUnicode_AsUTF8");
    API(new_dict, "PyDict_New"); API(set_item, "PyDict_SetItemString");
    API(from_utf8, "PyUnicode_FromString"); API(run, "PyRun_String"); API(decref, "Py_DecRef");
    API(clear_error, "PyErr_Clear");
#undef API
    if (api.ensure && api.release && api.get_item && api.utf8 && api.new_dict && api.set_item
        && api.from_utf8 && api.run && api.decref && api.clear_error) return 0;
    say(m, "the running Python lacks a function of its C API (PyGILState_Ensure, PyDict_GetItemString, "
        "PyUnicode_AsUTF8, PyRun_String, ...)");
    return -1;
}

/* Run in the host's Python before the wrapped instantiate: the FMU's module (slavemodule.txt)
 * is imported as pythonfmu would import it.  pythonfmu reports a failed import as Fatal
 * (pythonfmu3 throws while it holds the GIL: the host hangs); here it is an error that names
 * the missing module, the interpreter and how to choose another.  The folder put on sys.path
 * for the import is taken off again (pythonfmu puts it there itself). */
static const char IMPORT_CHECK[] =
    "import importlib, os, sys\n"
    "problem = ''\n"
    "sys.path.insert(0, resources)\n"
    "try:\n"
    "    importlib.import_module(module)\n"
    "except BaseException as exc:\n"
    "    chosen = os.environ.get('" ENV_PYTHON "')\n"
    "    problem = ('the FMU\\'s Python code cannot be imported: %s: %s (Python %s at %s; %s). '\n"
    "               % (type(exc).__name__, exc, '%d.%d.%d' % sys.version_info[:3], sys.executable,\n"
    "                  '" ENV_PYTHON "=%s' % chosen if chosen else '" ENV_PYTHON " is not set'))\n"
    "    if isinstance(exc, ImportError):\n"
    "        problem += ('Install %s in that Python, or point the FMU at a Python that has it '\n"
    "                    'by setting " ENV_PYTHON "=/path/to/bin/python before starting the host.'\n"
    "                    % ((exc.name or '').partition('.')[0] or 'the missing package'))\n"
    "finally:\n"
    "    for i, entry in enumerate(sys.path):\n"
    "        if entry is resources:\n"
    "            del sys.path[i]\n"
    "            break\n";

/* Whether the FMU's module in `resources` imports in the running Python; if not, why in `m`. */
static int importable(const char *resources, Message *m) {
    char path[PATH_MAX], module[256] = "";
    snprintf(path, sizeof path, "%s/slavemodule.txt", resources);
    FILE *f = fopen(path, "r");
    if (f) {
        if (!fgets(module, sizeof module, f)) module[0] = '\0';
        fclose(f);
    }
    module[strcspn(module, "\r\n")] = '\0';
    int gil = api.ensure();
    void *globals = api.new_dict();
    void *folder = api.from_utf8(resources), *name = api.from_utf8(module);
    int ok = 0;
    if (globals && folder && name && api.set_item(globals, "resources", folder) == 0
        && api.set_item(globals, "module", name) == 0) {
        void *done = api.run(IMPORT_CHECK, 257 /* Py_file_input */, globals, globals);
        void *problem = done ? api.get_item(globals, "problem") : NULL;
        const char *text = problem ? api.utf8(problem) : NULL;
        if (!done || !text) say(m, "the import check of the FMU's Python code failed");
        else if (text[0]) say(m, "%s", text);
        else ok = 1;
        if (done) api.decref(done);
    } else {
        say(m, "the running Python cannot run the import check of the FMU's Python code");
    }
    api.clear_error();
    if (name) api.decref(name);
    if (folder) api.decref(folder);
    if (globals) api.decref(globals);
    api.release(gil);
    return ok ? 0 : -1;
}

/* Why the FMU state `state` (a Python dict made by the FMU's _fmu_state_from_bytes) is not one
 * this FMU can restore, copied into `why`; 0 if it is one.  See fmu_common/slave_core.py. */
static int invalid_state(void *state, char *why, size_t size) {
    int gil = api.ensure();
    void *reason = api.get_item(state, "invalid");  /* borrowed; NULL if absent */
    const char *text = reason ? api.utf8(reason) : NULL;
    if (reason) snprintf(why, size, "%s", text ? text : "not an FMU state of this FMU");
    api.release(gil);
    return reason != NULL;
}

/* ---- loading the wrapped binary --------------------------------------------------------- */

#if FMI_MAJOR == 2
#define WRAPPED_FUNCTIONS(X)                                                                 \
    X(fmi2Instantiate) X(fmi2FreeInstance) X(fmi2SetupExperiment)                            \
    X(fmi2EnterInitializationMode) X(fmi2ExitInitializationMode) X(fmi2Terminate)            \
    X(fmi2Reset) X(fmi2GetReal) X(fmi2GetInteger) X(fmi2GetBoolean) X(fmi2GetString)         \
    X(fmi2SetReal) X(fmi2SetInteger) X(fmi2SetBoolean) X(fmi2SetString) X(fmi2GetFMUstate)  \
    X(fmi2SetFMUstate) X(fmi2FreeFMUstate) X(fmi2SerializedFMUstateSize)                     \
    X(fmi2SerializeFMUstate) X(fmi2DeSerializeFMUstate) X(fmi2GetDirectionalDerivative)      \
    X(fmi2SetRealInputDerivatives) X(fmi2GetRealOutputDerivatives) X(fmi2DoStep)             \
    X(fmi2CancelStep) X(fmi2GetStatus) X(fmi2GetRealStatus) X(fmi2GetIntegerStatus)          \
    X(fmi2GetBooleanStatus) X(fmi2GetStringStatus)
#else
#define WRAPPED_FUNCTIONS(X)                                                                 \
    X(fmi3InstantiateCoSimulation) X(fmi3FreeInstance) X(fmi3EnterInitializationMode)        \
    X(fmi3ExitInitializationMode) X(fmi3Terminate) X(fmi3Reset) X(fmi3GetFloat64)            \
    X(fmi3GetInt32) X(fmi3GetBoolean) X(fmi3GetString) X(fmi3SetFloat64) X(fmi3SetInt32)     \
    X(fmi3SetBoolean) X(fmi3SetString) X(fmi3GetFMUState) X(fmi3SetFMUState)                 \
    X(fmi3FreeFMUState) X(fmi3SerializedFMUStateSize) X(fmi3SerializeFMUState)              \
    X(fmi3DeserializeFMUState) X(fmi3DoStep)
#endif

/* The wrapped binary's functions, as real_<name>. */
#define DECLARE(name) static name##TYPE *real_##name;
WRAPPED_FUNCTIONS(DECLARE)

/* Make sure Python runs and the wrapped binary is loaded; called with `lock` held. */
static int load(Message *m, Message *skipped) {
    if (wrapped) return 0;
    char folder[PATH_MAX];
    if (own_folder(folder, sizeof folder) != 0) {
        say(m, "cannot locate this FMU's binaries folder");
        return -1;
    }
    int (*host_python)(void) = (int (*)(void))dlsym(RTLD_DEFAULT, "Py_IsInitialized");
    python_symbols = RTLD_DEFAULT;
    if (!host_python || !host_python()) {  /* else: the host runs Python, which is used as it is */
        Python py;
        if (find_python(folder, &py, m, skipped) != 0 || start_python(&py, m) != 0) return -1;
        snprintf(python_used, sizeof python_used, "Python %s at %s (%s), started by this FMU",
                 py.version, py.executable, py.packages);
    }
    if (find_api(m) != 0) return -1;
    char path[PATH_MAX];
    snprintf(path, sizeof path, "%s/" WRAPPED, folder);
    void *handle = dlopen(path, RTLD_NOW | RTLD_LOCAL | RTLD_NODELETE);
    if (!handle) {
        say(m, "cannot load %s (%s)", path, dlerror());
        return -1;
    }
    const char *missing = NULL;  /* the first function the wrapped binary lacks */
#define FILL(name)                                                                           \
    if (!missing && !(real_##name = (name##TYPE *)dlsym(handle, #name))) missing = #name;
    WRAPPED_FUNCTIONS(FILL)
#undef FILL
    if (missing) {
        say(m, "%s lacks the function %s", path, missing);
        return -1;
    }
    finalize_wrapped = (void (*)(void))dlsym(handle, "finalizePythonInterpreter");
    atexit(release_python_state);  /* registered after the binary's static destructors: runs first */
    wrapped = handle;
    return 0;
}

/* ---- instances -------------------------------------------------------------------------- */

/* An instance of the wrapped binary, with what the host asked for when it made it. */
typedef struct Tracked {
    struct Tracked *next;
    void *instance;          /* the wrapped binary's handle, which the host holds too */
    int errors;              /* messages of status Error or Fatal logged during the current call */
    int instantiating;       /* in the wrapped instantiate: its Fatal messages are logged as Error */
    char *resources;         /* the resource folder as pythonfmu is given it (a plain path) */
    char *alias;             /* a folder of ours holding a link to the resources, or NULL */
    int logging_on;          /* the host's debug logging ... */
    size_t n_categories;     /* ... restricted to these categories, if any */
    char **categories;
    char *name;
    void **states;           /* the FMU states this instance handed out and not yet freed */
    size_t n_states, states_size;
#if FMI_MAJOR == 2
    fmi2CallbackFunctions host, ours;  /* ours: the host's, with our logger and environment */
#else
    fmi3InstanceEnvironment environment;
    fmi3LogMessageCallback logMessage;
    fmi3IntermediateUpdateCallback intermediateUpdate;
#endif
} Tracked;

static Tracked *tracked;  /* every live instance made through fmi*Instantiate*, under `lock` */

/* The live instance `instance` of this FMU, or NULL (a null or foreign handle). */
static Tracked *find(void *instance) {
    pthread_mutex_lock(&lock);
    Tracked *t = tracked;
    while (t && t->instance != instance) t = t->next;
    pthread_mutex_unlock(&lock);
    return t;
}

static void free_categories(Tracked *t) {
    for (size_t i = 0; i < t->n_categories; i++) free(t->categories[i]);
    free(t->categories);
    t->categories = NULL;
    t->n_categories = 0;
}

static void forget(Tracked *t) {
    free_categories(t);
    if (t->alias) {
        char link[PATH_MAX];
        snprintf(link, sizeof link, "%s/resources", t->alias);
        unlink(link);
        rmdir(t->alias);
        free(t->alias);
    }
    free(t->resources);
    free(t->name);
    free(t->states);
    free(t);
}

/* The FMU states of an instance: a state is valid from the get or deserialize that made it to
 * the free; a host that uses another pointer (freed, made by another instance, or the state
 * passed where a pointer to it is due) is refused instead of crashing in pythonfmu. */
static int has_state(const Tracked *t, const void *state) {
    for (size_t i = 0; state && i < t->n_states; i++)
        if (t->states[i] == state) return 1;
    return 0;
}

static int track_state(Tracked *t, void *state) {
    if (t->n_states == t->states_size) {
        size_t size = t->states_size ? 2 * t->states_size : 8;
        void **grown = realloc(t->states, size * sizeof *grown);
        if (!grown) return -1;
        t->states = grown;
        t->states_size = size;
    }
    t->states[t->n_states++] = state;
    return 0;
}

static void untrack_state(Tracked *t, const void *state) {
    for (size_t i = 0; i < t->n_states; i++)
        if (t->states[i] == state) {
            t->states[i] = t->states[--t->n_states];
            return;
        }
}

/* fmi*SetDebugLogging: what reaches the host from now on (the wrapped binary logs everything). */
static int set_logging(Tracked *t, int on, size_t n, const char *const categories[]) {
    free_categories(t);
    t->logging_on = on;
    if (!on || n == 0) return OK;
    if (!categories) return ERROR;
    t->categories = calloc(n, sizeof *t->categories);
    if (!t->categories) return ERROR;
    for (size_t i = 0; i < n; i++) {
        t->categories[t->n_categories] = strdup(categories[i] ? categories[i] : "");
        if (!t->categories[t->n_categories]) return ERROR;
        t->n_categories++;
    }
    return OK;
}

/* The category of a message that came without one (pythonfmu's C++ side sends none). */
static const char *category_of(int status, const char *category) {
    if (category && category[0]) return category;
    static const char *by_status[] = {"logAll", "logStatusWarning", "logStatusDiscard",
                                      "logStatusError", "logStatusFatal"};
    return status >= OK && status <= FATAL ? by_status[status] : "logAll";
}

/* Whether a message goes on to the host: errors always (they are not debug messages), the rest
 * with debug logging on, in a category the host chose ("logAll" or none chosen: every one). */
static int passes(const Tracked *t, int status, const char *category) {
    if (status >= ERROR) return 1;
    if (!t->logging_on || t->n_categories == 0) return t->logging_on;
    for (size_t i = 0; i < t->n_categories; i++)
        if (!strcmp(t->categories[i], category) || !strcmp(t->categories[i], "logAll")) return 1;
    return 0;
}

/* Log statuses have the same numbers in FMI 2.0 and 3.0: OK 0, Warning 1, Error 3. */
typedef void Emit(void *context, int status, const char *category, const char *text);

/* What an instantiation tells the host's logger: why it failed, a candidate Python that was
 * passed over on the way to the one started, or (with logging on) which Python was started. */
static void report(Emit *emit, void *context, int created, int loggingOn, const Message *error,
                   const Message *skipped) {
    char text[2 * MESSAGE_SIZE];
    if (!created) {
        if (error->used) emit(context, ERROR, "logStatusError", error->text);
    } else if (skipped->used) {
        snprintf(text, sizeof text, "running on %s; passed over %s", python_used, skipped->text);
        emit(context, WARNING, "logStatusWarning", text);
    } else if (loggingOn && python_used[0]) {
        snprintf(text, sizeof text, "running on %s", python_used);
        emit(context, OK, "logEvents", text);
    }
}

/* ---- the arguments of an instantiation ------------------------------------------------ */

/* Whether `s` is UTF-8 as Python decodes it strictly (no overlong forms, no surrogates, at most
 * U+10FFFF): pythonfmu turns every string of the host into a Python str, and a failure is Fatal. */
static int is_utf8(const char *s) {
    const unsigned char *p = (const unsigned char *)s;
    while (*p) {
        unsigned c = *p++;
        if (c < 0x80) continue;
        int more = c >= 0xF0 ? 3 : c >= 0xE0 ? 2 : c >= 0xC2 ? 1 : -1;
        if (more < 0 || c > 0xF4) return 0;
        unsigned code = c & (0x3F >> more);
        for (int i = 0; i < more; i++, p++) {
            if ((*p & 0xC0) != 0x80) return 0;
            code = code << 6 | (*p & 0x3F);
        }
        if ((more == 2 && (code < 0x800 || (code >= 0xD800 && code <= 0xDFFF)))
            || (more == 3 && (code < 0x10000 || code > 0x10FFFF)))
            return 0;
    }
    return 1;
}

static int hex_digit(char c) {
    return c >= '0' && c <= '9' ? c - '0' : c >= 'a' && c <= 'f' ? c - 'a' + 10
         : c >= 'A' && c <= 'F' ? c - 'A' + 10 : -1;
}

/* The local path of a file URI (file:///p, file://localhost/p, file:/p), percent-decoded. */
static int path_of_uri(const char *uri, char *path, size_t size, Message *m) {
    const char *rest = uri + 5;  /* after "file:" */
    if (!strncmp(rest, "//", 2)) {
        const char *host = rest + 2, *slash = strchr(host, '/');
        size_t n = slash ? (size_t)(slash - host) : strlen(host);
        if (!slash || (n && !(n == 9 && !strncasecmp(host, "localhost", 9)))) {
            say(m, "the resource location %s names no local folder (file:///path or "
                "file://localhost/path)", uri);
            return -1;
        }
        rest = slash;
    } else if (rest[0] != '/') {
        say(m, "the resource location %s is not an absolute file URI (file:///path)", uri);
        return -1;
    }
    size_t j = 0;
    for (const char *p = rest; *p; p++) {
        int hi, lo;
        char c = *p;
        if (c == '%') {
            if ((hi = hex_digit(p[1])) < 0 || (lo = hex_digit(p[2])) < 0 || (hi == 0 && lo == 0)) {
                say(m, "the resource location %s has an invalid percent-encoding at \"%.3s\"", uri, p);
                return -1;
            }
            c = (char)(hi << 4 | lo);
            p += 2;
        }
        if (j + 1 >= size) {
            say(m, "the resource location %s is too long", uri);
            return -1;
        }
        path[j++] = c;
    }
    path[j] = '\0';
    return 0;
}

/* The first line of `folder`/`file` into `out` ("" if it cannot be read). */
static void first_line(const char *folder, const char *file, char *out, size_t size) {
    char path[PATH_MAX];
    out[0] = '\0';
    if (snprintf(path, sizeof path, "%s/%s", folder, file) >= (int)sizeof path) return;
    FILE *f = fopen(path, "r");
    if (!f) return;
    if (!fgets(out, (int)size, f)) out[0] = '\0';
    fclose(f);
    out[strcspn(out, "\r\n")] = '\0';
}

/* The location as pythonfmu takes it: it replaces every "%20" by a space and drops the first
 * "file://", nothing else; a folder whose path has either is reached through a link of ours. */
static int pythonfmu_path(Tracked *t, const char *folder, Message *m) {
    if (!strstr(folder, "%20") && !strstr(folder, "file://")) {
        t->resources = strdup(folder);
        return t->resources ? 0 : -1;
    }
    const char *tmp = getenv("TMPDIR");
    char alias[PATH_MAX], link[PATH_MAX];
    snprintf(alias, sizeof alias, "%s/sdmrac-fmu-XXXXXX", tmp && tmp[0] == '/' ? tmp : "/tmp");
    if (strstr(alias, "%20") || strstr(alias, "file://") || !mkdtemp(alias)) {
        say(m, "the resource folder %s has \"%%20\" or \"file://\" in its path, which pythonfmu "
            "cannot take, and no folder for a link to it could be made (%s)", folder, strerror(errno));
        return -1;
    }
    snprintf(link, sizeof link, "%s/resources", alias);
    t->alias = strdup(alias);
    if (!t->alias || symlink(folder, link) != 0) {
        say(m, "cannot link %s from %s (%s)", folder, link, strerror(errno));
        if (!t->alias) rmdir(alias);
        return -1;
    }
    t->resources = strdup(link);
    return t->resources ? 0 : -1;
}

/* Check what the host passes to fmi*Instantiate*: the instance name, the GUID / token (this
 * FMU's, from resources/instantiation-token.txt, which the build writes) and the resource
 * location (FMI 2.0: a file URI; FMI 3.0: a path), which must be this FMU's resources folder.
 * pythonfmu crashes, aborts or hangs on most bad values.  Fills t->resources; 0 if all pass. */
static int checked_instantiation(Tracked *t, const char *name, const char *token,
                                 const char *location, Message *m) {
    const char *kind = FMI_MAJOR == 2 ? "GUID" : "instantiationToken";
    char folder[PATH_MAX], own[PATH_MAX], expected[512], found[512];
    if (!name || !is_utf8(name)) {
        say(m, "the instance name is %s", name ? "not UTF-8" : "NULL");
        return -1;
    }
    if (!location || !location[0]) {
        say(m, "the resource location is %s: this FMU needs its resources folder", location ? "empty" : "NULL");
        return -1;
    }
    if (!strncasecmp(location, "file:", 5)) {
        if (path_of_uri(location, folder, sizeof folder, m) != 0) return -1;
    } else if (FMI_MAJOR == 2) {
        say(m, "the resource location %s is not a file URI (file:///path/to/resources)", location);
        return -1;
    } else if (snprintf(folder, sizeof folder, "%s", location) >= (int)sizeof folder) {
        say(m, "the resource path is too long");
        return -1;
    }
    for (size_t n = strlen(folder); n > 1 && folder[n - 1] == '/'; n--) folder[n - 1] = '\0';
    struct stat st;
    if (!is_utf8(folder)) {
        say(m, "the resource folder %s is not a UTF-8 path, which Python cannot take", folder);
        return -1;
    }
    if (stat(folder, &st) != 0 || !S_ISDIR(st.st_mode)) {
        say(m, "the resource folder %s (from \"%s\") %s", folder, location,
            stat(folder, &st) != 0 ? "does not exist" : "is not a folder");
        return -1;
    }
    if (own_folder(own, sizeof own) != 0 || strlen(own) + 16 >= sizeof own) {
        say(m, "cannot locate this FMU's binaries folder");
        return -1;
    }
    strcat(own, "/../../resources");
    first_line(own, TOKEN, expected, sizeof expected);
    if (!expected[0]) {
        say(m, "this FMU's %s is missing (%s/%s): the FMU is incomplete", kind, own, TOKEN);
        return -1;
    }
    if (!token || strcmp(token, expected) != 0) {
        say(m, "the %s %s%s%s is not this FMU's, %s (see its modelDescription.xml)", kind,
            token ? "\"" : "", token ? token : "NULL", token ? "\"" : "", expected);
        return -1;
    }
    first_line(folder, TOKEN, found, sizeof found);
    if (strcmp(found, expected) != 0) {
        say(m, "the resource folder %s is not this FMU's (%s)", folder,
            found[0] ? "it belongs to another FMU" : "it has no " TOKEN);
        return -1;
    }
    return pythonfmu_path(t, folder, m);
}

/* checked_instantiation, with a refusal's message prefixed by the function's name. */
static int check_instantiation(Tracked *t, const char *name, const char *token,
                               const char *location, Message *m) {
    char text[MESSAGE_SIZE] = "";
    Message why = {text, sizeof text, 0};
    if (checked_instantiation(t, name, token, location, &why) == 0) return 0;
    say(m, "%s: %s", FMI_MAJOR == 2 ? "fmi2Instantiate" : "fmi3InstantiateCoSimulation", text);
    return -1;
}

/* The wrapped binary's instantiate function, called with `t`'s callbacks and the rest of the
 * host's arguments in `request`: the instance it makes, or NULL. */
typedef void *MakeInstance(Tracked *t, const void *request);

/* Load Python and the wrapped binary, then make the instance with `make` and count it; tell the
 * host's logger (`emit`) how that went.  `t` is kept while the instance lives, else freed. */
static void *instantiate(Tracked *t, MakeInstance *make, const void *request, const char *name,
                         const char *token, const char *location, Emit *emit, void *context,
                         int loggingOn) {
    char error_text[MESSAGE_SIZE] = "", skipped_text[MESSAGE_SIZE] = "";
    Message error = {error_text, sizeof error_text, 0};
    Message skipped = {skipped_text, sizeof skipped_text, 0};
    void *instance = NULL;
    pthread_mutex_lock(&lock);
    if (!t || !t->name) say(&error, "out of memory");
    else if (check_instantiation(t, name, token, location, &error) == 0
             && load(&error, &skipped) == 0 && importable(t->resources, &error) == 0) {
        t->instantiating = 1;
        instance = make(t, request);
        t->instantiating = 0;
        if (instance) {
            live_instances++;
            t->instance = instance;
            t->next = tracked;
            tracked = t;
        }
    }
    if (!instance && t) forget(t);
    pthread_mutex_unlock(&lock);
    report(emit, context, instance != NULL, loggingOn, &error, &skipped);
    return instance;
}

/* The wrapped binary's free of `t`'s instance, and of the FMU states it still holds. */
typedef void FreeWrapped(Tracked *t);

/* Free an instance (and the FMU states it still holds, which die with it); after the last
 * one, release the wrapped binary's Python state.  Anything but a live instance is ignored. */
static void free_instance(void *handle, FreeWrapped *free_wrapped) {
    if (!handle) return;
    pthread_mutex_lock(&lock);
    for (Tracked **t = &tracked; *t; t = &(*t)->next)
        if ((*t)->instance == handle) {
            Tracked *gone = *t;
            *t = gone->next;
            free_wrapped(gone);
            forget(gone);
            if (--live_instances == 0) release_python_state();
            break;
        }
    pthread_mutex_unlock(&lock);
}

/* A call served by the wrapped binary is
 *
 *     Tracked *t = begin_call(handle);
 *     if (!t) return Error;                          (not a live instance)
 *     if (<a check refuses the call>) return Error;  (the check logged why)
 *     return end_call(t, real_<function>(handle, ...));
 *
 * begin_call finds the instance and clears its count of the errors the FMU logs; the checks
 * only read the arguments, so no error is logged through the wrapped binary before the call. */
static inline Tracked *begin_call(void *handle) {
    Tracked *t = find(handle);
    if (t) t->errors = 0;
    return t;
}

/* The status of a served call: its OK, Warning or Discard becomes Error if the FMU logged an
 * error meanwhile (the Python side refuses a call by logging an error and returning). */
static inline int end_call(const Tracked *t, int status) {
    return t->errors && status < ERROR ? ERROR : status;
}

static void emit_for(const Tracked *t, int status, const char *text);

/* Log `format` as an Error of `function` on `t`'s logger (if there is an instance) and return
 * ERROR: a call refused by the loader itself. */
static int refuse(const Tracked *t, const char *function, const char *format, ...)
    __attribute__((format(printf, 3, 4)));
static int refuse(const Tracked *t, const char *function, const char *format, ...) {
    if (!t) return ERROR;
    char text[MESSAGE_SIZE];
    int n = snprintf(text, sizeof text, "%s: ", function);
    va_list args;
    va_start(args, format);
    vsnprintf(text + n, sizeof text - (size_t)n, format, args);
    va_end(args);
    emit_for(t, ERROR, text);
    return ERROR;
}

/* The checks of a call's arguments: each returns 1 after refusing the call (the caller then
 * returns Error), 0 if the arguments pass. */

/* A pointer argument the function writes through or reads from. */
static int pointer_missing(const Tracked *t, const char *function, const void *pointer,
                           const char *what) {
    if (pointer) return 0;
    refuse(t, function, "%s is NULL", what);
    return 1;
}

/* A value-reference array and a value array of `n` entries, as the FMI functions take them:
 * NULL is allowed only for n = 0. */
static int arrays_missing(const Tracked *t, const char *function, const void *vr, size_t n,
                          const void *values) {
    if (n == 0 || (vr && values)) return 0;
    refuse(t, function, "%s is NULL for %zu value references",
           !vr ? "the value reference array" : "the value array", n);
    return 1;
}

/* A null string cannot reach Python (it would arrive as None). */
static int string_missing(const Tracked *t, const char *function, const char *const values[],
                          size_t n) {
    for (size_t i = 0; i < n; i++)
        if (!values[i]) {
            refuse(t, function, "a value is a NULL string");
            return 1;
        }
    return 0;
}

/* A string that is not UTF-8 cannot reach Python (pythonfmu's conversion fails: Fatal). */
static int string_not_utf8(const Tracked *t, const char *function, const char *const values[],
                           size_t n) {
    for (size_t i = 0; i < n; i++)
        if (!is_utf8(values[i])) {
            refuse(t, function, "value %zu is not a UTF-8 string; nothing was set", i + 1);
            return 1;
        }
    return 0;
}

/* START_TIME_VR is the loader's own way into the FMU (the FMI 3.0 start time, the FMU's time),
 * in no modelDescription: a host's get or set of it is refused as any unknown reference is. */
static int reserved_reference(const Tracked *t, const char *function, const unsigned int vr[],
                              size_t n) {
    for (size_t i = 0; i < n; i++)
        if (vr[i] == START_TIME_VR) {
            int get = strstr(function, "Get") != NULL;
            refuse(t, function, "value reference %u (asked for as %s) is not a variable of this FMU; "
                   "nothing was %s", vr[i], function + 7, get ? "read" : "set");
            return 1;
        }
    return 0;
}

/* The state must be one this instance made and has not freed. */
static int state_not_live(const Tracked *t, const char *function, const void *state) {
    if (pointer_missing(t, function, state, "the FMU state")) return 1;
    if (has_state(t, state)) return 0;
    refuse(t, function, "the FMU state %p is not a live state of this instance (freed, or made "
           "by another)", state);
    return 1;
}

#if FMI_MAJOR == 2
#include "fmi2_functions.c"
#else
#include "fmi3_functions.c"
#endif
