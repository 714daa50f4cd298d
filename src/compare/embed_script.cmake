# Embeds a text file as a C++ string constant: cmake -DIN=file -DOUT=file.cpp -DNAME=kName -P embed_script.cmake
file(READ "${IN}" S)
string(FIND "${S}" ")PYSCRIPT\"" bad)
if(NOT bad EQUAL -1)
  message(FATAL_ERROR "${IN} contains the raw-string delimiter")
endif()
file(WRITE "${OUT}.tmp" "// generated from ${IN} by embed_script.cmake\nnamespace bokeh::compare {\nextern const char* const ${NAME};\nconst char* const ${NAME} = R\"PYSCRIPT(${S})PYSCRIPT\";\n}  // namespace bokeh::compare\n")
file(RENAME "${OUT}.tmp" "${OUT}")
