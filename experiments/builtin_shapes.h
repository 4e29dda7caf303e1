// Shape files built into the binary (generated from docs/brush/ at build
// time, client/CMakeLists.txt), so the CLI needs no source tree at run time.
#ifndef RPGPE_EXPERIMENTS_BUILTIN_SHAPES_H_
#define RPGPE_EXPERIMENTS_BUILTIN_SHAPES_H_

namespace rpgpe {

// docs/brush/kanji.shapes: the kanji 木 and 人 (the composite drawing of
// `rpgpe experiment brush`).
extern const char kKanjiShapes[];

}  // namespace rpgpe

#endif  // RPGPE_EXPERIMENTS_BUILTIN_SHAPES_H_
