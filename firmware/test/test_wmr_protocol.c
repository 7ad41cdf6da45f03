/*
 * Native unit test of wmr_protocol.c against the shared test vectors
 * (test/vectors/serial_protocol.json, also used by test/test_protocol.py).
 * Usage: test_wmr_protocol path/to/serial_protocol.json
 * Prints one line per failure and "N passed, N failed" last; exit 1 on failure.
 */
#include <ctype.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "wmr_protocol.h"

/* ---- a minimal JSON reader, enough for the vectors file ---------------- */

enum json_kind { J_NULL, J_BOOL, J_NUMBER, J_STRING, J_ARRAY, J_OBJECT };

typedef struct json {
  enum json_kind kind;
  double number;
  long long integer;
  char *string;        /* J_STRING value */
  struct json **items; /* J_ARRAY items, J_OBJECT values */
  char **keys;         /* J_OBJECT keys */
  int count;
} json;

static const char *skip_ws(const char *p)
{
  while (*p && isspace((unsigned char)*p)) {
    ++p;
  }
  return p;
}

static json *json_new(enum json_kind kind)
{
  json *value = calloc(1, sizeof *value);
  if (!value) {
    exit(2);
  }
  value->kind = kind;
  return value;
}

static json *parse_value(const char **p);

static char *parse_string(const char **p)
{
  const char *s = *p + 1;
  size_t cap = 16, len = 0;
  char *out = malloc(cap);
  while (*s && *s != '"') {
    char c = *s++;
    if (c == '\\') {
      c = *s++;
      if (c == 'n') c = '\n';
      else if (c == 't') c = '\t';
      else if (c == 'u') { c = '?'; s += 4; }  /* not used by the vectors */
    }
    if (len + 2 > cap) {
      cap *= 2;
      out = realloc(out, cap);
    }
    out[len++] = c;
  }
  out[len] = '\0';
  *p = *s ? s + 1 : s;
  return out;
}

static void append(json *container, char *key, json *item)
{
  container->items = realloc(container->items, sizeof(json *) * (container->count + 1));
  container->keys = realloc(container->keys, sizeof(char *) * (container->count + 1));
  container->items[container->count] = item;
  container->keys[container->count] = key;
  ++container->count;
}

static json *parse_value(const char **p)
{
  json *value;
  *p = skip_ws(*p);
  if (**p == '{' || **p == '[') {
    char close = **p == '{' ? '}' : ']';
    value = json_new(**p == '{' ? J_OBJECT : J_ARRAY);
    *p = skip_ws(*p + 1);
    while (**p && **p != close) {
      char *key = NULL;
      if (value->kind == J_OBJECT) {
        key = parse_string(p);
        *p = skip_ws(*p);
        if (**p == ':') ++*p;
      }
      append(value, key, parse_value(p));
      *p = skip_ws(*p);
      if (**p == ',') *p = skip_ws(*p + 1);
    }
    if (**p) ++*p;
    return value;
  }
  if (**p == '"') {
    value = json_new(J_STRING);
    value->string = parse_string(p);
    return value;
  }
  if (strncmp(*p, "true", 4) == 0 || strncmp(*p, "false", 5) == 0) {
    value = json_new(J_BOOL);
    value->integer = **p == 't';
    *p += value->integer ? 4 : 5;
    return value;
  }
  if (strncmp(*p, "null", 4) == 0) {
    *p += 4;
    return json_new(J_NULL);
  }
  value = json_new(J_NUMBER);
  {
    char *end;
    value->integer = strtoll(*p, &end, 10);
    value->number = strtod(*p, &end);
    *p = end;
  }
  return value;
}

static void json_free(json *value)
{
  int i;
  for (i = 0; i < value->count; ++i) {
    free(value->keys[i]);
    json_free(value->items[i]);
  }
  free(value->keys);
  free(value->items);
  free(value->string);
  free(value);
}

static json *get(const json *object, const char *key)
{
  int i;
  for (i = 0; object && object->kind == J_OBJECT && i < object->count; ++i) {
    if (strcmp(object->keys[i], key) == 0) {
      return object->items[i];
    }
  }
  fprintf(stderr, "missing key %s\n", key);
  exit(2);
}

static int hex_to_bytes(const char *hex, uint8_t *out, int cap)
{
  int len = 0;
  while (hex[0] && hex[1] && len < cap) {
    unsigned int byte;
    sscanf(hex, "%2x", &byte);
    out[len++] = (uint8_t)byte;
    hex += 2;
  }
  return len;
}

/* ---- the checks --------------------------------------------------------- */

static int passed;
static int failed;

static void check(int ok, const char *what, const char *name)
{
  if (ok) {
    ++passed;
  } else {
    ++failed;
    printf("FAIL %s: %s\n", what, name);
  }
}

static long long field(const json *fields, const char *key)
{
  return get(fields, key)->integer;
}

static float ffield(const json *fields, const char *key)
{
  return (float)get(fields, key)->number;
}

/* Build a message from the vector's type name and fields. */
static int build(const json *vector, wmr_msg_t *msg)
{
  const char *type = get(vector, "type")->string;
  const json *f = get(vector, "fields");
  memset(msg, 0, sizeof *msg);
  msg->seq = (uint8_t)get(vector, "seq")->integer;
  if (strcmp(type, "Hello") == 0) {
    msg->type = WMR_MSG_HELLO;
    msg->u.hello.host_version = (uint8_t)field(f, "host_version");
  } else if (strcmp(type, "SetSpeed") == 0) {
    msg->type = WMR_MSG_SET_SPEED;
    msg->u.set_speed.left = (int32_t)field(f, "left");
    msg->u.set_speed.right = (int32_t)field(f, "right");
  } else if (strcmp(type, "Stop") == 0) {
    msg->type = WMR_MSG_STOP;
  } else if (strcmp(type, "ResetCounters") == 0) {
    msg->type = WMR_MSG_RESET_COUNTERS;
  } else if (strcmp(type, "SetPid") == 0) {
    msg->type = WMR_MSG_SET_PID;
    msg->u.set_pid.kp = ffield(f, "kp");
    msg->u.set_pid.ki = ffield(f, "ki");
    msg->u.set_pid.kd = ffield(f, "kd");
    msg->u.set_pid.kf = ffield(f, "kf");
  } else if (strcmp(type, "SetConfig") == 0) {
    msg->type = WMR_MSG_SET_CONFIG;
    msg->u.set_config.sample_period_ms = (uint16_t)field(f, "sample_period_ms");
    msg->u.set_config.watchdog_ms = (uint16_t)field(f, "watchdog_ms");
  } else if (strcmp(type, "HelloReply") == 0) {
    msg->type = WMR_MSG_HELLO_REPLY;
    msg->u.hello_reply.protocol_version = (uint8_t)field(f, "protocol_version");
    msg->u.hello_reply.fw_major = (uint8_t)field(f, "fw_major");
    msg->u.hello_reply.fw_minor = (uint8_t)field(f, "fw_minor");
    msg->u.hello_reply.board = (uint8_t)field(f, "board");
    msg->u.hello_reply.boot_id = (uint16_t)field(f, "boot_id");
    msg->u.hello_reply.sample_period_ms = (uint16_t)field(f, "sample_period_ms");
    msg->u.hello_reply.watchdog_ms = (uint16_t)field(f, "watchdog_ms");
    msg->u.hello_reply.time_us = (uint32_t)field(f, "time_us");
  } else if (strcmp(type, "EncoderReport") == 0) {
    msg->type = WMR_MSG_ENCODER;
    msg->u.encoder.time_us = (uint32_t)field(f, "time_us");
    msg->u.encoder.left = (int32_t)field(f, "left");
    msg->u.encoder.right = (int32_t)field(f, "right");
    msg->u.encoder.status = (uint8_t)field(f, "status");
    msg->u.encoder.rx_errors = (uint8_t)field(f, "rx_errors");
  } else if (strcmp(type, "Ack") == 0) {
    msg->type = WMR_MSG_ACK;
    msg->u.ack.cmd_type = (uint8_t)field(f, "cmd_type");
    msg->u.ack.cmd_seq = (uint8_t)field(f, "cmd_seq");
    msg->u.ack.result = (uint8_t)field(f, "result");
  } else {
    return 0;
  }
  return 1;
}

/* Field-wise comparison (the union's padding is not compared). */
static int same(const wmr_msg_t *a, const wmr_msg_t *b)
{
  if (a->type != b->type || a->seq != b->seq) {
    return 0;
  }
  switch (a->type) {
    case WMR_MSG_HELLO: return a->u.hello.host_version == b->u.hello.host_version;
    case WMR_MSG_SET_SPEED:
      return a->u.set_speed.left == b->u.set_speed.left &&
             a->u.set_speed.right == b->u.set_speed.right;
    case WMR_MSG_SET_PID:
      return a->u.set_pid.kp == b->u.set_pid.kp && a->u.set_pid.ki == b->u.set_pid.ki &&
             a->u.set_pid.kd == b->u.set_pid.kd && a->u.set_pid.kf == b->u.set_pid.kf;
    case WMR_MSG_SET_CONFIG:
      return a->u.set_config.sample_period_ms == b->u.set_config.sample_period_ms &&
             a->u.set_config.watchdog_ms == b->u.set_config.watchdog_ms;
    case WMR_MSG_HELLO_REPLY:
      return a->u.hello_reply.protocol_version == b->u.hello_reply.protocol_version &&
             a->u.hello_reply.fw_major == b->u.hello_reply.fw_major &&
             a->u.hello_reply.fw_minor == b->u.hello_reply.fw_minor &&
             a->u.hello_reply.board == b->u.hello_reply.board &&
             a->u.hello_reply.boot_id == b->u.hello_reply.boot_id &&
             a->u.hello_reply.sample_period_ms == b->u.hello_reply.sample_period_ms &&
             a->u.hello_reply.watchdog_ms == b->u.hello_reply.watchdog_ms &&
             a->u.hello_reply.time_us == b->u.hello_reply.time_us;
    case WMR_MSG_ENCODER:
      return a->u.encoder.time_us == b->u.encoder.time_us &&
             a->u.encoder.left == b->u.encoder.left &&
             a->u.encoder.right == b->u.encoder.right &&
             a->u.encoder.status == b->u.encoder.status &&
             a->u.encoder.rx_errors == b->u.encoder.rx_errors;
    case WMR_MSG_ACK:
      return a->u.ack.cmd_type == b->u.ack.cmd_type && a->u.ack.cmd_seq == b->u.ack.cmd_seq &&
             a->u.ack.result == b->u.ack.result;
    default: return 1;
  }
}

static const json *frame_named(const json *frames, const char *name)
{
  int i;
  for (i = 0; i < frames->count; ++i) {
    if (strcmp(get(frames->items[i], "name")->string, name) == 0) {
      return frames->items[i];
    }
  }
  return NULL;
}

int main(int argc, char **argv)
{
  FILE *file;
  long size;
  char *text;
  const char *cursor;
  json *root, *list;
  int i, j;
  uint8_t a[600], b[600];

  if (argc != 2) {
    fprintf(stderr, "usage: %s serial_protocol.json\n", argv[0]);
    return 2;
  }
  file = fopen(argv[1], "rb");
  if (!file) {
    perror(argv[1]);
    return 2;
  }
  fseek(file, 0, SEEK_END);
  size = ftell(file);
  fseek(file, 0, SEEK_SET);
  text = malloc((size_t)size + 1);
  if (fread(text, 1, (size_t)size, file) != (size_t)size) {
    return 2;
  }
  text[size] = '\0';
  fclose(file);
  cursor = text;
  root = parse_value(&cursor);

  check(get(root, "protocol_version")->integer == WMR_PROTOCOL_VERSION, "version", "header");

  list = get(get(root, "crc"), "cases");
  for (i = 0; i < list->count; ++i) {
    const char *hex = get(list->items[i], "data_hex")->string;
    int len = hex_to_bytes(hex, a, sizeof a);
    check(wmr_crc32(a, (uint16_t)len) == (uint32_t)get(list->items[i], "crc")->integer,
          "crc", hex);
  }

  list = get(root, "cobs");
  for (i = 0; i < list->count; ++i) {
    const char *hex = get(list->items[i], "data_hex")->string;
    int len = hex_to_bytes(hex, a, sizeof a);
    int enc_len = hex_to_bytes(get(list->items[i], "encoded_hex")->string, b, sizeof b);
    uint8_t out[600];
    uint16_t got = wmr_cobs_encode(a, (uint16_t)len, out);
    check(got == enc_len && memcmp(out, b, got) == 0, "cobs encode", hex);
    check(wmr_cobs_decode(b, (uint16_t)enc_len, out, sizeof out) == len &&
              memcmp(out, a, (size_t)len) == 0,
          "cobs decode", hex);
  }

  list = get(root, "frames");
  for (i = 0; i < list->count; ++i) {
    const json *vector = list->items[i];
    const char *name = get(vector, "name")->string;
    wmr_msg_t msg, decoded;
    wmr_parser_t parser;
    int wire_len = hex_to_bytes(get(vector, "frame_hex")->string, b, sizeof b);
    int found = 0;
    uint16_t got;
    check(build(vector, &msg), "known type", name);
    check(wmr_payload_size(msg.type) * 2 == (int)strlen(get(vector, "payload_hex")->string),
          "payload size", name);
    got = wmr_encode(&msg, a, sizeof a);
    check(got == wire_len && memcmp(a, b, got) == 0, "encode", name);
    wmr_parser_init(&parser);
    for (j = 0; j < wire_len; ++j) {
      if (wmr_parser_feed(&parser, b[j], &decoded)) {
        ++found;
        check(same(&decoded, &msg), "decode fields", name);
      }
    }
    check(found == 1 && parser.frames == 1, "decode one frame", name);
  }

  list = get(root, "invalid");
  for (i = 0; i < list->count; ++i) {
    const json *vector = list->items[i];
    const char *name = get(vector, "name")->string;
    const char *error = get(vector, "error")->string;
    wmr_parser_t parser;
    wmr_msg_t decoded;
    int len = hex_to_bytes(get(vector, "wire_hex")->string, b, sizeof b);
    int found = 0;
    wmr_parser_init(&parser);
    for (j = 0; j < len; ++j) {
      found += wmr_parser_feed(&parser, b[j], &decoded);
    }
    check(found == 0, "rejected", name);
    check(parser.crc_errors == (strcmp(error, "crc") == 0) &&
              parser.format_errors == (strcmp(error, "format") == 0) &&
              parser.overflows == (strcmp(error, "overflow") == 0),
          "error kind", name);
  }

  list = get(root, "streams");
  for (i = 0; i < list->count; ++i) {
    const json *vector = list->items[i];
    const char *name = get(vector, "name")->string;
    const json *expected = get(vector, "frames");
    wmr_parser_t parser;
    wmr_msg_t decoded;
    int len = hex_to_bytes(get(vector, "wire_hex")->string, b, sizeof b);
    int found = 0;
    wmr_parser_init(&parser);
    for (j = 0; j < len; ++j) {
      if (wmr_parser_feed(&parser, b[j], &decoded)) {
        wmr_msg_t msg;
        const json *frame = found < expected->count
                                ? frame_named(get(root, "frames"), expected->items[found]->string)
                                : NULL;
        check(frame != NULL && build(frame, &msg) && same(&decoded, &msg), "stream frame",
              name);
        ++found;
      }
    }
    check(found == expected->count, "stream count", name);
    check(parser.crc_errors == get(vector, "crc_errors")->integer &&
              parser.format_errors == get(vector, "format_errors")->integer &&
              parser.overflows == get(vector, "overflows")->integer,
          "stream counters", name);
  }

  json_free(root);
  free(text);
  printf("%d passed, %d failed\n", passed, failed);
  return failed ? 1 : 0;
}
